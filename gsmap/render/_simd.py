"""Eight float32 lanes as a numba value: the compositing backward's hand-vectorised loop.

numba's loop vectoriser turns each loop over a run of pixels into its own vector loop and
reduces every running sum at the loop's end.  The backward keeps ten such sums per
intersection, over one or two half-tile runs of 1-16 vectors, so a fifth of its time went
to those reductions and to choosing between the vectoriser's loop versions (bench notes in
docs/benchmarks.md).  With ``Vec8`` a kernel holds the sums as vectors across both runs
and reduces them once per intersection.

``Vec8`` values come from ``vload``/``vsplat``; ``+ - * /`` act on two of them, comparisons
give a ``Mask8`` (``&`` combines masks), ``vselect(mask, a, b)`` picks per lane.  Arithmetic
carries LLVM's reassoc/contract/nsz flags (as the scalar kernels' fastmath), so products and
sums fuse into FMAs.  Loads and stores are unaligned (the scratch planes are 4-byte aligned
arrays) and unchecked: ``arr[off:off+8]`` must lie inside the array.
"""

from __future__ import annotations

import operator

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic, models, overload, register_model

_F32 = ir.FloatType()
_I32 = ir.IntType(32)
_V8 = ir.VectorType(_F32, 8)
_M8 = ir.VectorType(ir.IntType(1), 8)
_VI8 = ir.VectorType(_I32, 8)
_FAST = ("reassoc", "contract", "nsz")


class Vec8Type(types.Type):
    def __init__(self):
        super().__init__(name="Vec8")


class Mask8Type(types.Type):
    def __init__(self):
        super().__init__(name="Mask8")


vec8 = Vec8Type()
mask8 = Mask8Type()


@register_model(Vec8Type)
class _Vec8Model(models.DataModel):
    """An LLVM <8 x float> in registers and local variables; in memory that numba manages
    (list items, heap tuples) a [8 x float], 4-byte aligned like any float32 array: stored
    there as the vector itself, at its natural 32-byte alignment, it crashed the process
    whenever that memory was not so aligned."""

    _data = ir.ArrayType(_F32, 8)

    def get_value_type(self):
        return _V8

    def get_data_type(self):
        return self._data

    def as_data(self, builder, value):
        arr = ir.Constant(self._data, ir.Undefined)
        for i in range(8):
            arr = builder.insert_value(arr, builder.extract_element(value, _I32(i)), i)
        return arr

    def from_data(self, builder, value):
        vec = ir.Constant(_V8, ir.Undefined)
        for i in range(8):
            vec = builder.insert_element(vec, builder.extract_value(value, i), _I32(i))
        return vec

    def load_from_data_pointer(self, builder, ptr, align=None):
        return builder.load(builder.bitcast(ptr, _V8.as_pointer()), align=4)

    def as_argument(self, builder, value):
        return value

    def from_argument(self, builder, value):
        return value

    def as_return(self, builder, value):
        return value

    def from_return(self, builder, value):
        return value


@register_model(Mask8Type)
class _Mask8Model(models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type, _M8)


def _lane_pointer(context, builder, aryty, ary, off):
    a = context.make_array(aryty)(context, builder, ary)
    return builder.bitcast(builder.gep(a.data, [off]), _V8.as_pointer())


@intrinsic
def vload(typingctx, arr, off):
    """arr[off:off+8] of a 1D float32 array."""
    if isinstance(arr, types.Array) and arr.dtype == types.float32 and isinstance(off, types.Integer):
        def codegen(context, builder, sig, args):
            return builder.load(_lane_pointer(context, builder, sig.args[0], args[0], args[1]), align=4)
        return vec8(arr, off), codegen
    return None


@intrinsic
def vstore(typingctx, arr, off, v):
    """arr[off:off+8] = v."""
    if isinstance(arr, types.Array) and arr.dtype == types.float32 and isinstance(off, types.Integer) and v == vec8:
        def codegen(context, builder, sig, args):
            builder.store(args[2], _lane_pointer(context, builder, sig.args[0], args[0], args[1]), align=4)
            return context.get_dummy_value()
        return types.void(arr, off, v), codegen
    return None


@intrinsic
def vsplat(typingctx, x):
    """Eight lanes of the scalar x (converted to float32)."""
    if isinstance(x, (types.Float, types.Integer)):
        def codegen(context, builder, sig, args):
            s = context.cast(builder, args[0], sig.args[0], types.float32)
            v = builder.insert_element(ir.Constant(_V8, ir.Undefined), s, _I32(0))
            return builder.shuffle_vector(v, ir.Constant(_V8, ir.Undefined), ir.Constant(_VI8, [0] * 8))
        return vec8(x), codegen
    return None


def _vv_intrinsic(build, operand=None, result=None):
    """An intrinsic of two operands of the type ``operand`` (default Vec8) giving ``result``
    (default Vec8); build(builder, x, y) makes its IR."""
    def typer(typingctx, a, b):
        if a == (operand or vec8) and b == (operand or vec8):
            def codegen(context, builder, sig, args):
                return build(builder, args[0], args[1])
            return (result or vec8)(a, b), codegen
        return None
    return intrinsic(typer)


_vadd = _vv_intrinsic(lambda b, x, y: b.fadd(x, y, flags=_FAST))
_vsub = _vv_intrinsic(lambda b, x, y: b.fsub(x, y, flags=_FAST))
_vmul = _vv_intrinsic(lambda b, x, y: b.fmul(x, y, flags=_FAST))
_vdiv = _vv_intrinsic(lambda b, x, y: b.fdiv(x, y, flags=_FAST))
vmin = _vv_intrinsic(lambda b, x, y: b.select(b.fcmp_ordered("<", x, y), x, y))
vmin.__doc__ = "Lane-wise min (x where x < y, else y: numpy's min of two finite floats)."
vmax = _vv_intrinsic(lambda b, x, y: b.select(b.fcmp_ordered(">", x, y), x, y))
vmax.__doc__ = "Lane-wise max (x where x > y, else y)."


_mand = _vv_intrinsic(lambda b, x, y: b.and_(x, y), operand=mask8, result=mask8)


@intrinsic
def vselect(typingctx, m, a, b):
    """a where the mask is set, else b."""
    if m == mask8 and a == vec8 and b == vec8:
        def codegen(context, builder, sig, args):
            return builder.select(args[0], args[1], args[2])
        return vec8(m, a, b), codegen
    return None


def _unary(fname, doc):
    def typer(typingctx, a):
        if a == vec8:
            def codegen(context, builder, sig, args):
                fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_V8, [_V8]), fname)
                return builder.call(fn, [args[0]])
            return vec8(a), codegen
        return None
    typer.__doc__ = doc
    return intrinsic(typer)


vrint = _unary("llvm.rint.v8f32", "Lane-wise round to nearest even.")
vabs = _unary("llvm.fabs.v8f32", "Lane-wise |x|.")


@intrinsic
def vexp2_int(typingctx, r):
    """2^r per lane for integral r in [-126, 127] (exponent bits)."""
    if r == vec8:
        def codegen(context, builder, sig, args):
            e = builder.add(builder.fptosi(args[0], _VI8), ir.Constant(_VI8, [127] * 8))
            return builder.bitcast(builder.shl(e, ir.Constant(_VI8, [23] * 8)), _V8)
        return vec8(r), codegen
    return None


@intrinsic
def vsum(typingctx, a):
    """The sum of the eight lanes (reassociated) as a float32."""
    if a == vec8:
        def codegen(context, builder, sig, args):
            fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_F32, [_F32, _V8]),
                                                "llvm.vector.reduce.fadd.v8f32")
            return builder.call(fn, [ir.Constant(_F32, 0.0), args[0]], fastmath=_FAST)
        return types.float32(a), codegen
    return None


@intrinsic
def vsum8(typingctx, a0, a1, a2, a3, a4, a5, a6, a7):
    """The eight lane sums of eight vectors as one vector (sum of a_j in lane j): a
    transposing add tree, 21 instructions against 48 for eight separate reductions."""
    if all(a == vec8 for a in (a0, a1, a2, a3, a4, a5, a6, a7)):
        def codegen(context, builder, sig, args):
            def pair(x, y, lo, hi):
                return builder.fadd(builder.shuffle_vector(x, y, ir.Constant(_VI8, lo)),
                                    builder.shuffle_vector(x, y, ir.Constant(_VI8, hi)), flags=_FAST)
            ev, od = [0, 8, 2, 10, 4, 12, 6, 14], [1, 9, 3, 11, 5, 13, 7, 15]
            t = [pair(args[2 * i], args[2 * i + 1], ev, od) for i in range(4)]
            lo2, hi2 = [0, 1, 8, 9, 4, 5, 12, 13], [2, 3, 10, 11, 6, 7, 14, 15]
            u0, u1 = pair(t[0], t[1], lo2, hi2), pair(t[2], t[3], lo2, hi2)
            return pair(u0, u1, [0, 1, 2, 3, 8, 9, 10, 11], [4, 5, 6, 7, 12, 13, 14, 15])
        return vec8(a0, a1, a2, a3, a4, a5, a6, a7), codegen
    return None


def _overload_binary(op, impl, lhs, rhs):
    @overload(op)
    def _ov(a, b):
        if a == lhs and b == rhs:
            return lambda a, b: impl(a, b)
        return None


for _op, _impl in ((operator.add, _vadd), (operator.sub, _vsub), (operator.mul, _vmul), (operator.truediv, _vdiv)):
    _overload_binary(_op, _impl, vec8, vec8)
for _op, _cmp in ((operator.lt, "<"), (operator.le, "<="), (operator.gt, ">"), (operator.ge, ">=")):
    _overload_binary(_op, _vv_intrinsic(lambda b, x, y, _c=_cmp: b.fcmp_ordered(_c, x, y), result=mask8), vec8, vec8)
_overload_binary(operator.and_, _mand, mask8, mask8)
