"""Eight runs in one vector register: an ``<8 x double>`` type for numba kernels.

numba's LLVM leaves a loop over a fixed 8 lanes scalar, and vectorises a run-time length only
behind alias checks with its accumulators in memory (docs/performance.md, "Runs in SIMD
lanes"). These intrinsics write the vector type out: ``load`` / ``store`` eight consecutive
doubles of a flat array (or uint64s, a ``UintLanes``), ``add``, ``sub``, ``mul``, ``div``, ``sqrt`` and ``splat`` lane by
lane, ``element`` / ``insert`` one lane, and ``gather`` / ``scatter``, which move eight runs'
consecutive elements into and out of the lane layout as an 8 × 8 transpose in registers. Each
arithmetic one is one IEEE operation per lane (the square root correctly rounded, as the scalar
one), with no fused multiply-add (LLVM contracts only under fast-math flags, which are not
set), so a lane computes bit for bit what the scalar code computes in the same order; on a CPU
with narrower vectors LLVM splits each operation, with the same results.

The operators ``+ − · /`` and unary ``−`` (with a float or an integer on either side, in every
lane), ``math.sqrt``, ``math.sin`` and ``math.cos`` (the scalar libm call lane by lane) take the
type too, so a scalar helper written with them (``scalar.radii`` …) runs on eight runs' values
as it runs on one run's.

A kernel keeps arrays in the lane layout ``(…, LANES)`` flattened: element ``(i, j)`` of lane
``l`` at ``(i · n + j) · LANES + l``.
"""

from __future__ import annotations

import math
import operator
from typing import Any

import numba
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic, models, overload, register_model

LANES = 8
MIN_RUNS = (
    4  # a block of fewer runs goes one run at a time: 8 lanes cost about 3-4 runs' scalar loops
)
_VECTOR = ir.VectorType(ir.DoubleType(), LANES)


class Lanes(types.Type):
    """numba's type of an ``<8 x double>`` value."""

    def __init__(self) -> None:
        super().__init__(name="Lanes")


class UintLanes(types.Type):
    """numba's type of an ``<8 x i64>`` value, one uint64 a lane (``cosim.sensors.pcg``'s
    eight random streams)."""

    def __init__(self) -> None:
        super().__init__(name="UintLanes")


lanes, uint_lanes = Lanes(), UintLanes()
_UINT_VECTOR = ir.VectorType(ir.IntType(64), LANES)


@register_model(Lanes)
class _LanesModel(models.PrimitiveModel):
    def __init__(self, dmm: Any, fe_type: Any) -> None:
        super().__init__(dmm, fe_type, _VECTOR)


@register_model(UintLanes)
class _UintLanesModel(models.PrimitiveModel):
    def __init__(self, dmm: Any, fe_type: Any) -> None:
        super().__init__(dmm, fe_type, _UINT_VECTOR)


def _vector_of(array_type: Any) -> tuple[Any, Any]:
    """The lane type of a flat array's elements (float64 or uint64) and its LLVM vector."""
    if array_type.dtype == types.uint64:
        return uint_lanes, _UINT_VECTOR
    return lanes, _VECTOR


def _pointer(context: Any, builder: Any, array_type: Any, array: Any, index: Any) -> Any:
    data = context.make_array(array_type)(context, builder, array).data
    vector = _vector_of(array_type)[1]
    return builder.bitcast(builder.gep(data, [index]), vector.as_pointer())


@intrinsic
def load(typingctx: Any, array: Any, index: Any) -> Any:
    """``array[index : index + LANES]`` of a flat contiguous float64 (or uint64) array."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        return builder.load(_pointer(context, builder, sig.args[0], *args), align=8)

    return _vector_of(array)[0](array, index), codegen


@intrinsic
def store(typingctx: Any, array: Any, index: Any, value: Any) -> Any:
    """``array[index : index + LANES] = value``."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        builder.store(args[2], _pointer(context, builder, sig.args[0], args[0], args[1]), align=8)
        return context.get_dummy_value()

    return types.none(array, index, value), codegen


def _arithmetic(instruction: str, doc: str) -> Any:
    """The intrinsic applying the IR instruction ``instruction`` (``fadd`` …) lane by lane."""

    def typer(typingctx: Any, a: Any, b: Any) -> Any:
        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            return getattr(builder, instruction)(args[0], args[1])

        return lanes(a, b), codegen

    typer.__name__, typer.__doc__ = f"lanes_{instruction}", doc  # numba names its code after it
    return intrinsic(typer)


add = _arithmetic("fadd", "``a + b`` lane by lane.")
sub = _arithmetic("fsub", "``a − b`` lane by lane.")
mul = _arithmetic("fmul", "``a · b`` lane by lane.")
div = _arithmetic("fdiv", "``a / b`` lane by lane.")


@intrinsic
def sqrt(typingctx: Any, a: Any) -> Any:
    """``√a`` lane by lane (LLVM's ``llvm.sqrt``, as numba's scalar ``math.sqrt``)."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        fnty = ir.FunctionType(_VECTOR, [_VECTOR])
        fn = cgutils.get_or_insert_function(builder.module, fnty, f"llvm.sqrt.v{LANES}f64")
        return builder.call(fn, [args[0]])

    return lanes(a), codegen


@intrinsic
def splat(typingctx: Any, x: Any) -> Any:
    """The float ``x`` in every lane."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        one = builder.insert_element(ir.Constant(_VECTOR, ir.Undefined), args[0], ir.IntType(32)(0))
        return builder.shuffle_vector(
            one, one, ir.Constant(ir.VectorType(ir.IntType(32), LANES), [0] * LANES)
        )

    return lanes(types.float64), codegen


@intrinsic
def element(typingctx: Any, v: Any, i: Any) -> Any:
    """Lane ``i`` of ``v`` (a float, or a uint64 of a ``UintLanes``)."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        return builder.extract_element(args[0], args[1])

    return (types.uint64 if isinstance(v, UintLanes) else types.float64)(v, i), codegen


@intrinsic
def insert(typingctx: Any, v: Any, i: Any, x: Any) -> Any:
    """``v`` with lane ``i`` set to ``x`` (a float, or a uint64 in a ``UintLanes``)."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        return builder.insert_element(args[0], args[2], args[1])

    return v(v, i, types.uint64 if isinstance(v, UintLanes) else types.float64), codegen


_NUMBER = (types.Float, types.Integer)


def _operator(op: Any, lane_op: Any) -> None:
    """``op`` on two lane vectors, or a lane vector and a number (in every lane, as a float)."""

    @overload(op)
    def typer(a, b):  # noqa: ANN001, ANN202  (numba matches the implementation's signature)
        if isinstance(a, Lanes) and isinstance(b, Lanes):
            return lambda a, b: lane_op(a, b)
        if isinstance(a, Lanes) and isinstance(b, _NUMBER):
            return lambda a, b: lane_op(a, splat(float(b)))
        if isinstance(a, _NUMBER) and isinstance(b, Lanes):
            return lambda a, b: lane_op(splat(float(a)), b)
        return None


for _op, _lane_op in (
    (operator.add, add),
    (operator.sub, sub),
    (operator.mul, mul),
    (operator.truediv, div),
):
    _operator(_op, _lane_op)


@overload(operator.neg)
def _neg(a):  # noqa: ANN001, ANN202
    if isinstance(a, Lanes):  # −0 − a: the sign flipped, as the scalar negation
        return lambda a: sub(splat(-0.0), a)
    return None


@overload(math.sqrt)
def _sqrt(a):  # noqa: ANN001, ANN202
    if isinstance(a, Lanes):
        return lambda a: sqrt(a)
    return None


def _each_lane(fn: Any) -> None:
    """``fn`` (a scalar math function) on lane vectors: the scalar call on each lane."""

    @overload(fn)
    def typer(x):  # noqa: ANN001, ANN202
        if not isinstance(x, Lanes):
            return None

        def impl(x):  # noqa: ANN001, ANN202
            y = x
            for i in range(LANES):
                y = insert(y, i, fn(element(x, i)))
            return y

        return impl


_each_lane(math.sin)
_each_lane(math.cos)


def _transpose(builder: Any, rows: list[Any]) -> list[Any]:
    """The 8 × 8 transpose of eight vectors: element ``l`` of result ``k`` is element ``k`` of
    ``rows[l]``. Each round swaps bit ``h`` of the row and the column index: rows ``a`` and
    ``b = a + h`` trade the elements whose column has that bit clear in ``b``, set in ``a``."""
    for h in (1, 2, 4):
        upper = [i % (2 * h) >= h for i in range(LANES)]  # the column index has bit h set
        mask_a = [LANES + i - h if up else i for i, up in enumerate(upper)]
        mask_b = [LANES + i if up else i + h for i, up in enumerate(upper)]
        out = list(rows)
        for a in (a for a in range(LANES) if a % (2 * h) < h):
            out[a] = _shuffle(builder, rows[a], rows[a + h], mask_a)
            out[a + h] = _shuffle(builder, rows[a], rows[a + h], mask_b)
        rows = out
    return rows


def _shuffle(builder: Any, a: Any, b: Any, mask: list[int]) -> Any:
    """Elements ``mask`` of ``a`` (0 … 7) and ``b`` (8 … 15)."""
    return builder.shuffle_vector(a, b, ir.Constant(ir.VectorType(ir.IntType(32), LANES), mask))


def _transposing_copy(to_lanes: bool) -> Any:
    def typer(typingctx: Any, runs: Any, start: Any, stride: Any, layout: Any, index: Any) -> Any:
        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            flat, first, step, packed, at = args
            run_at = [
                _pointer(
                    context,
                    builder,
                    sig.args[0],
                    flat,
                    builder.add(first, builder.mul(step, ir.Constant(step.type, lane))),
                )
                for lane in range(LANES)
            ]
            lane_at = [
                _pointer(
                    context, builder, sig.args[3], packed, builder.add(at, ir.Constant(at.type, k))
                )
                for k in range(0, LANES * LANES, LANES)
            ]
            src, dst = (run_at, lane_at) if to_lanes else (lane_at, run_at)
            values = _transpose(builder, [builder.load(p, align=8) for p in src])
            for value, p in zip(values, dst, strict=True):
                builder.store(value, p, align=8)
            return context.get_dummy_value()

        return types.none(runs, start, stride, layout, index), codegen

    typer.__name__ = (
        "lanes_gather" if to_lanes else "lanes_scatter"
    )  # numba names its code after it
    typer.__doc__ = (
        "``layout[index + LANES·k + l] = runs[start + l·stride + k]`` for ``k, l < LANES``: "
        "eight consecutive doubles of eight runs ``stride`` apart into the lane layout."
        if to_lanes
        else "``runs[start + l·stride + k] = layout[index + LANES·k + l]`` for ``k, l < LANES``: "
        "the inverse of :func:`gather`."
    )
    return intrinsic(typer)


gather = _transposing_copy(to_lanes=True)
scatter = _transposing_copy(to_lanes=False)


@numba.njit(cache=True)
def pack(runs, first, block, m, layout):  # noqa: ANN001, ANN201
    """``m`` consecutive doubles of runs ``first … first + block − 1`` of ``runs`` (flat,
    ``m`` a run) into lanes ``0 … block − 1`` of the flat lane layout ``layout``: a full block
    by :func:`gather`."""
    full = m - m % LANES if block == LANES else 0
    for k in range(0, full, LANES):
        gather(runs, first * m + k, m, layout, k * LANES)
    for lane in range(block):
        for k in range(full, m):
            layout[k * LANES + lane] = runs[(first + lane) * m + k]


@numba.njit(cache=True)
def unpack(layout, runs, first, block, m):  # noqa: ANN001, ANN201
    """The inverse of :func:`pack`: lanes ``0 … block − 1`` back into their runs."""
    unpack_strided(layout, runs, first * m, m, block, m)


@numba.njit(cache=True)
def unpack_strided(layout, runs, first, stride, block, m):  # noqa: ANN001, ANN201
    """:func:`unpack` into runs ``stride`` apart (``runs[first + l · stride + k]``, ``k < m``)."""
    full = m - m % LANES if block == LANES else 0
    for k in range(0, full, LANES):
        scatter(runs, first + k, stride, layout, k * LANES)
    for lane in range(block):
        for k in range(full, m):
            runs[first + lane * stride + k] = layout[k * LANES + lane]
