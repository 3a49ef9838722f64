"""Float32 lane vectors as numba values: the compositing kernels' hand-vectorised loops.

numba's loop vectoriser turns each loop over a run of pixels into its own vector loop and
reduces every running sum at the loop's end.  The backward keeps ten such sums per
intersection, over one or two half-tile runs of 1-16 rows, so a fifth of its time went
to those reductions and to choosing between the vectoriser's loop versions (bench notes in
docs/benchmarks.md).  With ``Vec16`` (two consecutive half rows of a tile half, 16 pixels, a
step; since session 14, before that ``Vec8``, one half row) a kernel holds the sums as
vectors across both runs and reduces them once per intersection.

The compositing kernels also move their tiles' pixel state to and from the images with
``Vec8``, a half row of eight pixels at a time: ``vstore3``/``vload3`` for the interleaved
[H,W,3] channels (scalar stores at numba's signed indices cost a fifth of the forward kernel).

``Vec8``/``Vec16`` values come from ``vload``/``vload16``, ``vsplat``/``vsplat16`` or
``vsplat_like``; ``+ - * /`` act on two of one width, comparisons give a ``Mask8``/``Mask16``
(``&`` and ``|`` combine masks, ``vany`` asks whether any lane is set), ``vselect(mask, a, b)``
picks per lane; ``vfold`` adds a Vec16's two halves into a Vec8.  Arithmetic carries LLVM's
reassoc/contract/nsz flags (as the scalar kernels' fastmath), so products and sums fuse into
FMAs.  Loads and stores are unaligned
(the scratch planes are 4-byte aligned arrays) and unchecked: ``arr[off:off+n]`` must lie
inside the array.
"""

from __future__ import annotations

import operator

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic, models, overload, register_model

_F32 = ir.FloatType()
_I32 = ir.IntType(32)
_V8 = ir.VectorType(_F32, 8)
_VI8 = ir.VectorType(_I32, 8)
_FAST = ("reassoc", "contract", "nsz")


def _vt(n):
    return ir.VectorType(_F32, n)


def _vit(n):
    return ir.VectorType(_I32, n)


class VecType(types.Type):
    """n float32 lanes (8: Vec8, a half row; 16: Vec16, two half rows of a tile half)."""

    def __init__(self, n):
        self.n = n
        super().__init__(name=f"Vec{n}")


class MaskType(types.Type):
    def __init__(self, n):
        self.n = n
        super().__init__(name=f"Mask{n}")


vec8, vec16 = VecType(8), VecType(16)
mask8, mask16 = MaskType(8), MaskType(16)


@register_model(VecType)
class _VecModel(models.DataModel):
    """An LLVM <n x float> in registers and local variables; in memory that numba manages
    (list items, heap tuples) a [n x float], 4-byte aligned like any float32 array: stored
    there as the vector itself, at its natural alignment, it crashed the process whenever
    that memory was not so aligned."""

    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type)
        self._n = fe_type.n
        self._vec = _vt(self._n)
        self._data = ir.ArrayType(_F32, self._n)

    def get_value_type(self):
        return self._vec

    def get_data_type(self):
        return self._data

    def as_data(self, builder, value):
        arr = ir.Constant(self._data, ir.Undefined)
        for i in range(self._n):
            arr = builder.insert_value(arr, builder.extract_element(value, _I32(i)), i)
        return arr

    def from_data(self, builder, value):
        vec = ir.Constant(self._vec, ir.Undefined)
        for i in range(self._n):
            vec = builder.insert_element(vec, builder.extract_value(value, i), _I32(i))
        return vec

    def load_from_data_pointer(self, builder, ptr, align=None):
        return builder.load(builder.bitcast(ptr, self._vec.as_pointer()), align=4)

    def as_argument(self, builder, value):
        return value

    def from_argument(self, builder, value):
        return value

    def as_return(self, builder, value):
        return value

    def from_return(self, builder, value):
        return value


@register_model(MaskType)
class _MaskModel(models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type, ir.VectorType(ir.IntType(1), fe_type.n))


def _lane_pointer(context, builder, aryty, ary, off, vtype=_V8):
    """arr[off] of a 1D array as a pointer to an LLVM vector of type vtype."""
    a = context.make_array(aryty)(context, builder, ary)
    return builder.bitcast(builder.gep(a.data, [off]), vtype.as_pointer())


def _vload(n):
    def typer(typingctx, arr, off):
        if isinstance(arr, types.Array) and arr.dtype == types.float32 and isinstance(off, types.Integer):
            def codegen(context, builder, sig, args):
                return builder.load(_lane_pointer(context, builder, sig.args[0], args[0], args[1], _vt(n)), align=4)
            return VecType(n)(arr, off), codegen
        return None
    typer.__doc__ = f"arr[off:off+{n}] of a 1D float32 array."
    return intrinsic(typer)


vload, vload16 = _vload(8), _vload(16)


@intrinsic
def vstore(typingctx, arr, off, v):
    """arr[off:off+n] = v (n lanes)."""
    if isinstance(arr, types.Array) and arr.dtype == types.float32 and isinstance(off, types.Integer) and \
            isinstance(v, VecType):
        def codegen(context, builder, sig, args):
            builder.store(args[2], _lane_pointer(context, builder, sig.args[0], args[0], args[1], _vt(v.n)), align=4)
            return context.get_dummy_value()
        return types.void(arr, off, v), codegen
    return None


def _splat(context, builder, x, xtype, n):
    s = context.cast(builder, x, xtype, types.float32)
    v = builder.insert_element(ir.Constant(_vt(n), ir.Undefined), s, _I32(0))
    return builder.shuffle_vector(v, ir.Constant(_vt(n), ir.Undefined), ir.Constant(_vit(n), [0] * n))


def _vsplat(n):
    def typer(typingctx, x):
        if isinstance(x, (types.Float, types.Integer)):
            def codegen(context, builder, sig, args):
                return _splat(context, builder, args[0], sig.args[0], n)
            return VecType(n)(x), codegen
        return None
    typer.__doc__ = f"{n} lanes of the scalar x (converted to float32)."
    return intrinsic(typer)


vsplat, vsplat16 = _vsplat(8), _vsplat(16)


@intrinsic
def vsplat_like(typingctx, x, like):
    """The scalar x in as many lanes as the vector like."""
    if isinstance(x, (types.Float, types.Integer)) and isinstance(like, VecType):
        def codegen(context, builder, sig, args):
            return _splat(context, builder, args[0], sig.args[0], like.n)
        return like(x, like), codegen
    return None


def _vv_intrinsic(build, operand=VecType, result=None):
    """An intrinsic of two operands of one type of the class ``operand`` (VecType or
    MaskType, any lane count) giving the same type, or the lane count's ``result`` class;
    build(builder, x, y) makes its IR."""
    def typer(typingctx, a, b):
        if isinstance(a, operand) and a == b:
            def codegen(context, builder, sig, args):
                return build(builder, args[0], args[1])
            return (a if result is None else result(a.n))(a, b), codegen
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


_mand = _vv_intrinsic(lambda b, x, y: b.and_(x, y), operand=MaskType)
_mor = _vv_intrinsic(lambda b, x, y: b.or_(x, y), operand=MaskType)


@intrinsic
def vany(typingctx, m):
    """Whether any lane of the mask is set."""
    if isinstance(m, MaskType):
        def codegen(context, builder, sig, args):
            bits = builder.bitcast(args[0], ir.IntType(m.n))
            return builder.icmp_unsigned("!=", bits, ir.Constant(ir.IntType(m.n), 0))
        return types.boolean(m), codegen
    return None


@intrinsic
def vselect(typingctx, m, a, b):
    """a where the mask is set, else b."""
    if isinstance(a, VecType) and a == b and m == MaskType(a.n):
        def codegen(context, builder, sig, args):
            return builder.select(args[0], args[1], args[2])
        return a(m, a, b), codegen
    return None


def _unary(fname, doc):
    """An intrinsic calling the LLVM vector intrinsic fname (a template of the lane count n)."""
    def typer(typingctx, a):
        if isinstance(a, VecType):
            def codegen(context, builder, sig, args):
                vt = _vt(a.n)
                fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vt, [vt]), fname.format(n=a.n))
                return builder.call(fn, [args[0]])
            return a(a), codegen
        return None
    typer.__doc__ = doc
    return intrinsic(typer)


vrint = _unary("llvm.rint.v{n}f32", "Lane-wise round to nearest even.")
vabs = _unary("llvm.fabs.v{n}f32", "Lane-wise |x|.")


@intrinsic
def vexp2_int(typingctx, r):
    """2^r per lane for integral r in [-126, 127] (exponent bits)."""
    if isinstance(r, VecType):
        def codegen(context, builder, sig, args):
            n = r.n
            e = builder.add(builder.fptosi(args[0], _vit(n)), ir.Constant(_vit(n), [127] * n))
            return builder.bitcast(builder.shl(e, ir.Constant(_vit(n), [23] * n)), _vt(n))
        return r(r), codegen
    return None


@intrinsic
def vsum(typingctx, a):
    """The sum of the lanes (reassociated) as a float32."""
    if isinstance(a, VecType):
        def codegen(context, builder, sig, args):
            fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_F32, [_F32, _vt(a.n)]),
                                                f"llvm.vector.reduce.fadd.v{a.n}f32")
            return builder.call(fn, [ir.Constant(_F32, 0.0), args[0]], fastmath=_FAST)
        return types.float32(a), codegen
    return None


@intrinsic
def vfold(typingctx, a):
    """Vec16 -> Vec8: lane j + lane j + 8 (the sums of a tile half's two rows)."""
    if a == vec16:
        def codegen(context, builder, sig, args):
            lo = builder.shuffle_vector(args[0], args[0], ir.Constant(_VI8, list(range(8))))
            hi = builder.shuffle_vector(args[0], args[0], ir.Constant(_VI8, list(range(8, 16))))
            return builder.fadd(lo, hi, flags=_FAST)
        return vec8(a), codegen
    return None


@intrinsic
def vlane_rows16(typingctx):
    """0 in lanes 0-7, 1 in lanes 8-15: which of the two half rows of a Vec16 a lane is in."""
    def codegen(context, builder, sig, args):
        return ir.Constant(_vt(16), [0.0] * 8 + [1.0] * 8)
    return vec16(), codegen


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


_V24 = ir.VectorType(_F32, 24)
# lane j of three vectors a, b, c at 3j, 3j+1, 3j+2 of the 24 (indices into a | b | c | undef)
_INTERLEAVE3 = [8 * c + j for j in range(8) for c in range(3)]


def _array_of(arr, dtype):
    return isinstance(arr, types.Array) and arr.dtype == dtype


@intrinsic
def vstore3(typingctx, arr, off, a, b, c):
    """arr[off:off+24] = a0 b0 c0 a1 b1 c1 ... (three channels of eight pixels, as an
    [H,W,3] image stores them)."""
    if _array_of(arr, types.float32) and isinstance(off, types.Integer) and a == b == c == vec8:
        def codegen(context, builder, sig, args):
            x, y, z = args[2:]
            ab = builder.shuffle_vector(x, y, ir.Constant(ir.VectorType(_I32, 16), list(range(16))))
            cu = builder.shuffle_vector(z, ir.Constant(_V8, ir.Undefined),
                                        ir.Constant(ir.VectorType(_I32, 16), list(range(16))))
            v = builder.shuffle_vector(ab, cu, ir.Constant(ir.VectorType(_I32, 24), _INTERLEAVE3))
            builder.store(v, _lane_pointer(context, builder, sig.args[0], args[0], args[1], _V24), align=4)
            return context.get_dummy_value()
        return types.void(arr, off, a, b, c), codegen
    return None


@intrinsic
def vload3(typingctx, arr, off):
    """The three channels (a, b, c) of the eight pixels at arr[off:off+24] (vstore3's layout)."""
    if _array_of(arr, types.float32) and isinstance(off, types.Integer):
        tup = types.UniTuple(vec8, 3)

        def codegen(context, builder, sig, args):
            v = builder.load(_lane_pointer(context, builder, sig.args[0], args[0], args[1], _V24), align=4)
            chans = [builder.shuffle_vector(v, ir.Constant(_V24, ir.Undefined),
                                            ir.Constant(_VI8, [3 * j + c for j in range(8)])) for c in range(3)]
            return context.make_tuple(builder, tup, chans)
        return tup(arr, off), codegen
    return None


@intrinsic
def vlanes(typingctx):
    """The lane numbers 0, 1, ..., 7 as floats."""
    def codegen(context, builder, sig, args):
        return ir.Constant(_V8, [float(j) for j in range(8)])
    return vec8(), codegen


@intrinsic
def vmaxlane(typingctx, a):
    """The largest of the eight lanes as a float32."""
    if a == vec8:
        def codegen(context, builder, sig, args):
            m = builder.extract_element(args[0], _I32(0))
            for j in range(1, 8):
                x = builder.extract_element(args[0], _I32(j))
                m = builder.select(builder.fcmp_ordered(">", x, m), x, m)
            return m
        return types.float32(a), codegen
    return None


def _overload_binary(op, impl, lhs, rhs):
    @overload(op)
    def _ov(a, b):
        if a == lhs and b == rhs:
            return lambda a, b: impl(a, b)
        return None


for _v, _m in ((vec8, mask8), (vec16, mask16)):
    for _op, _impl in ((operator.add, _vadd), (operator.sub, _vsub), (operator.mul, _vmul),
                       (operator.truediv, _vdiv)):
        _overload_binary(_op, _impl, _v, _v)
    for _op, _cmp in ((operator.lt, "<"), (operator.le, "<="), (operator.gt, ">"), (operator.ge, ">=")):
        _overload_binary(_op, _vv_intrinsic(lambda b, x, y, _c=_cmp: b.fcmp_ordered(_c, x, y), result=MaskType),
                         _v, _v)
    _overload_binary(operator.and_, _mand, _m, _m)
    _overload_binary(operator.or_, _mor, _m, _m)


@intrinsic
def scalar_only(typingctx, x):
    """x, through an empty inline-asm statement that LLVM cannot look into: a loop that
    computes it is not vectorised.  For loops of indexed loads (``a[idx[j], c]``) that LLVM
    would make AVX-512 gathers, one load per lane: on AMD's Zen 5 the gathers took 1.8x
    the time of the same loads one by one (session 18)."""
    if isinstance(x, (types.Integer, types.Float)):
        def codegen(context, builder, sig, args):
            ty = context.get_value_type(sig.args[0])
            reg = "x" if isinstance(sig.args[0], types.Float) else "r"
            return builder.asm(ir.FunctionType(ty, [ty]), "", f"={reg},0", [args[0]], side_effect=False)
        return x(x), codegen
    return None
