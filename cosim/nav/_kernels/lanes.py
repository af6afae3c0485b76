"""Eight runs in one vector register: an ``<8 x double>`` type for numba kernels.

numba's LLVM leaves a loop over a fixed 8 lanes scalar, and vectorises a run-time length only
behind alias checks with its accumulators in memory (docs/performance.md, "Runs in SIMD
lanes"). These intrinsics write the vector type out: ``load`` / ``store`` eight consecutive
doubles of a flat array, ``add``, ``sub``, ``mul``, ``div``, ``sqrt`` and ``splat`` lane by
lane. Each is one IEEE operation per lane (the square root correctly rounded, as the scalar one), with no fused multiply-add (LLVM contracts only under fast-math flags,
which are not set), so a lane computes bit for bit what the scalar code computes in the same
order; on a CPU with narrower vectors LLVM splits each operation, with the same results.

A kernel keeps arrays in the lane layout ``(…, LANES)`` flattened: element ``(i, j)`` of lane
``l`` at ``(i · n + j) · LANES + l``.
"""

from __future__ import annotations

from typing import Any

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic, models, register_model

LANES = 8
MIN_RUNS = (
    4  # a block of fewer runs goes one run at a time: 8 lanes cost about 3-4 runs' scalar loops
)
_VECTOR = ir.VectorType(ir.DoubleType(), LANES)


class Lanes(types.Type):
    """numba's type of an ``<8 x double>`` value."""

    def __init__(self) -> None:
        super().__init__(name="Lanes")


lanes = Lanes()


@register_model(Lanes)
class _LanesModel(models.PrimitiveModel):
    def __init__(self, dmm: Any, fe_type: Any) -> None:
        super().__init__(dmm, fe_type, _VECTOR)


def _pointer(context: Any, builder: Any, array_type: Any, array: Any, index: Any) -> Any:
    data = context.make_array(array_type)(context, builder, array).data
    return builder.bitcast(builder.gep(data, [index]), _VECTOR.as_pointer())


@intrinsic
def load(typingctx: Any, array: Any, index: Any) -> Any:
    """``array[index : index + LANES]`` of a flat contiguous float64 array."""

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        return builder.load(_pointer(context, builder, sig.args[0], *args), align=8)

    return lanes(array, index), codegen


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
