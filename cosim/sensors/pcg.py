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

from typing import Any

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

from cosim.lanes import LANES, lanes, uint_lanes

NUMBA_DEPENDS = {"cosim.lanes": "a05bf307539899f6"}  # draw_lanes returns the lane type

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
    r, hi, lo = _next_uint64(hi, lo, inc_hi, inc_lo)
    return finish_normal(r, hi, lo, inc_hi, inc_lo)


@numba.njit(cache=True, inline="always")
def finish_normal(
    r: np.uint64, hi: np.uint64, lo: np.uint64, inc_hi: np.uint64, inc_lo: np.uint64
) -> tuple[float, np.uint64, np.uint64]:
    """:func:`next_normal` from its first draw ``r`` (the state already past it): the ziggurat's
    test of ``r``, its wedge or tail where ``r`` falls outside the layer's box, and fresh draws
    after a rejection. Returns (normal, new state hi, new state lo)."""
    while True:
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
        r, hi, lo = _next_uint64(hi, lo, inc_hi, inc_lo)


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


# --- eight streams in vector lanes -------------------------------------------------------------
#
# The same PCG64 step and the ziggurat's first test for eight streams at once (one stream a lane
# of a ``lanes.UintLanes`` state): a lane's draw is its stream's, bit for bit; a lane whose draw the
# first test rejects (1.2 % of draws) is finished alone by :func:`finish_normal`.


_U64 = ir.IntType(64)
_VU64 = ir.VectorType(_U64, LANES)
_VF64 = ir.VectorType(ir.DoubleType(), LANES)


def _data(context: Any, builder: Any, array_type: Any, array: Any) -> Any:
    return context.make_array(array_type)(context, builder, array).data


@intrinsic
def draw_lanes(typingctx, hi, lo, inc_hi, inc_lo, ki, wi):  # noqa: ANN001, ANN201
    """One draw of eight streams: :func:`_next_uint64` lane by lane (the 64 × 64 → 128-bit
    product's high half from 32-bit halves), then the ziggurat's first test of
    :func:`finish_normal` (``ki, wi``: its tables). Returns ``(hi, lo, r, x, accepted)``: the
    new state, the draw, its normal where accepted (a lane vector) and the accepted lanes as
    bits of an integer (``2^LANES − 1``: all)."""
    ret = types.Tuple((uint_lanes, uint_lanes, uint_lanes, lanes, types.int64))

    def codegen(context, builder, sig, args):  # noqa: ANN001, ANN202
        hi, lo, ihi, ilo = args[:4]

        def c(x: int) -> Any:
            return ir.Constant(_VU64, [x] * LANES)

        mul_lo, mul_hi, m32, s32 = int(_MUL_LO), int(_MUL_HI), c(0xFFFFFFFF), c(32)
        new_lo = builder.mul(lo, c(mul_lo))
        a_lo, a_hi = builder.and_(lo, m32), builder.lshr(lo, s32)
        b_lo, b_hi = c(mul_lo & 0xFFFFFFFF), c(mul_lo >> 32)
        ll, hl = builder.mul(a_lo, b_lo), builder.mul(a_hi, b_lo)
        lh, hh = builder.mul(a_lo, b_hi), builder.mul(a_hi, b_hi)
        mid = builder.add(builder.add(builder.lshr(ll, s32), builder.and_(hl, m32)), lh)
        mulhi = builder.add(builder.add(hh, builder.lshr(hl, s32)), builder.lshr(mid, s32))
        new_hi = builder.add(
            mulhi, builder.add(builder.mul(lo, c(mul_hi)), builder.mul(hi, c(mul_lo)))
        )
        lo2 = builder.add(new_lo, ilo)
        carry = builder.zext(builder.icmp_unsigned("<", lo2, new_lo), _VU64)
        hi2 = builder.add(builder.add(new_hi, ihi), carry)
        x = builder.xor(hi2, lo2)
        rot = builder.lshr(hi2, c(58))
        back = builder.and_(builder.sub(c(64), rot), c(63))
        r = builder.or_(builder.lshr(x, rot), builder.shl(x, back))
        idx = builder.and_(r, c(0xFF))
        r8 = builder.lshr(r, c(8))
        rabs = builder.and_(builder.lshr(r8, c(1)), c(0x000FFFFFFFFFFFFF))
        negative = builder.icmp_unsigned("!=", builder.and_(r8, c(1)), c(0))
        k_at, w_at = (
            _data(context, builder, sig.args[4], args[4]),
            _data(context, builder, sig.args[5], args[5]),
        )
        kv, wv = ir.Constant(_VU64, ir.Undefined), ir.Constant(_VF64, ir.Undefined)
        for lane in range(LANES):
            at = ir.Constant(ir.IntType(32), lane)
            i = builder.extract_element(idx, at)
            kv = builder.insert_element(kv, builder.load(builder.gep(k_at, [i])), at)
            wv = builder.insert_element(wv, builder.load(builder.gep(w_at, [i])), at)
        xf = builder.fmul(builder.sitofp(rabs, _VF64), wv)  # rabs < 2^52: exact
        xf = builder.select(negative, builder.fneg(xf), xf)
        ok = builder.icmp_unsigned("<", rabs, kv)
        accepted = builder.zext(builder.bitcast(ok, ir.IntType(LANES)), ir.IntType(64))
        return context.make_tuple(builder, sig.return_type, [hi2, lo2, r, xf, accepted])

    return ret(hi, lo, inc_hi, inc_lo, ki, wi), codegen
