"""numpy's PCG64 bit generator and its ziggurat normal sampler, re-implemented in numba.

``normals(pcg64_state(g), n)`` returns the same ``n`` doubles as ``g.standard_normal(n)``, bit for
bit, and advances the state as numpy would; the inline ``next_normal`` lets a numba kernel (the
IMU error kernel) draw from many streams inside one loop without touching Python.

PCG64 is XSL-RR 128/64 (O'Neill 2014; numpy ``pcg64.h``); the normal is numpy's 256-layer
ziggurat ``random_standard_normal`` (Marsaglia & Tsang 2000; numpy ``distributions.c``), whose
tables numba ships. numba's on-disk cache of a kernel that inlines these functions is keyed on
the kernel's own file, so ``cosim/sensors/imu.py`` declares this module's kernel digest in its
``NUMBA_DEPENDS``, which a test keeps current.
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic
from numba.np.random._constants import (
    fi_double,
    ki_double,
    wi_double,
    ziggurat_nor_inv_r,
    ziggurat_nor_r,
)
from numpy.typing import NDArray

Array = NDArray[np.float64]

_MUL_HI = np.uint64(2549297995355413924)  # PCG_DEFAULT_MULTIPLIER_128 (numpy pcg64.h)
_MUL_LO = np.uint64(4865540595714422341)
_ONE = np.uint64(1)
_ZERO = np.uint64(0)


@intrinsic
def _mulhi(typingctx, a, b):  # noqa: ANN001, ANN202
    """High 64 bits of the 128-bit product of two uint64 (one ``mul`` instruction in LLVM IR)."""
    sig = types.uint64(types.uint64, types.uint64)

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
        i128 = ir.IntType(128)
        p = builder.mul(builder.zext(args[0], i128), builder.zext(args[1], i128))
        return builder.trunc(builder.lshr(p, ir.Constant(i128, 64)), ir.IntType(64))

    return sig, codegen


@numba.njit(cache=True, inline="always")
def _next_uint64(
    hi: np.uint64, lo: np.uint64, inc_hi: np.uint64, inc_lo: np.uint64
) -> tuple[np.uint64, np.uint64, np.uint64]:
    """PCG64 (XSL-RR 128/64): state = state·mult + inc; the output comes from the new state.

    Returns (output, new state hi, new state lo). The state lives in locals so that LLVM keeps
    it in registers.
    """
    new_lo = lo * _MUL_LO
    new_hi = _mulhi(lo, _MUL_LO) + lo * _MUL_HI + hi * _MUL_LO  # type: ignore[call-arg]
    lo2 = new_lo + inc_lo
    hi2 = new_hi + inc_hi + (_ONE if lo2 < new_lo else _ZERO)
    x = hi2 ^ lo2
    rot = hi2 >> np.uint64(58)
    return (x >> rot) | (x << ((np.uint64(64) - rot) & np.uint64(63))), hi2, lo2


@numba.njit(cache=True, inline="always")
def _to_double(r: np.uint64) -> float:
    return float(np.int64(r >> np.uint64(11))) * (1.0 / 9007199254740992.0)


@numba.njit(cache=True, inline="always")
def next_normal(
    hi: np.uint64, lo: np.uint64, inc_hi: np.uint64, inc_lo: np.uint64
) -> tuple[float, np.uint64, np.uint64]:
    """numpy's ``random_standard_normal`` (256-layer ziggurat) on a PCG64 state.

    Returns (normal, new state hi, new state lo).
    """
    while True:
        r, hi, lo = _next_uint64(hi, lo, inc_hi, inc_lo)
        idx = r & np.uint64(0xFF)
        r >>= np.uint64(8)
        rabs = (r >> _ONE) & np.uint64(0x000FFFFFFFFFFFFF)
        x = float(np.int64(rabs)) * wi_double[idx]  # rabs < 2^52: exact
        if r & _ONE:
            x = -x
        if rabs < ki_double[idx]:
            return x, hi, lo
        if idx == 0:
            while True:
                u1, hi, lo = _next_uint64(hi, lo, inc_hi, inc_lo)
                u2, hi, lo = _next_uint64(hi, lo, inc_hi, inc_lo)
                xx = -ziggurat_nor_inv_r * np.log1p(-_to_double(u1))
                yy = -np.log1p(-_to_double(u2))
                if yy + yy > xx * xx:
                    xx = ziggurat_nor_r + xx
                    return (-xx if (rabs >> np.uint64(8)) & _ONE else xx), hi, lo
        else:
            u, hi, lo = _next_uint64(hi, lo, inc_hi, inc_lo)
            if (fi_double[idx - 1] - fi_double[idx]) * _to_double(u) + fi_double[idx] < np.exp(
                -0.5 * x * x
            ):
                return x, hi, lo


@numba.njit(cache=True)
def normals(st: NDArray[np.uint64], n: int) -> Array:
    """``n`` standard normals from the PCG64 state ``st`` (advanced in place)."""
    out = np.empty(n)
    hi, lo, inc_hi, inc_lo = st[0], st[1], st[2], st[3]
    for i in range(n):
        out[i], hi, lo = next_normal(hi, lo, inc_hi, inc_lo)
    st[0], st[1] = hi, lo
    return out


def pcg64_state(gen: np.random.Generator) -> NDArray[np.uint64]:
    """The 128-bit state and increment of a PCG64 generator as ``[s_hi, s_lo, inc_hi, inc_lo]``."""
    s = gen.bit_generator.state
    if s["bit_generator"] != "PCG64":
        raise TypeError(f"need a PCG64 generator, got {s['bit_generator']}")
    m = (1 << 64) - 1
    st, inc = s["state"]["state"], s["state"]["inc"]
    return np.array([st >> 64, st & m, inc >> 64, inc & m], dtype=np.uint64)
