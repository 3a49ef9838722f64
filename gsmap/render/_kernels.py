"""numba kernels of the CPU backend: projection and its VJP, binning, compositing
forward and backward.  float32 throughout the hot loops.

Layout conventions
------------------
* ``rows`` [N, PK] float32, one 64-byte cache line per Gaussian, written by the
  projection in the Gaussians' order and read in place by the compositing (the tile lists
  hold Gaussian indices), hold everything the compositing reads about one Gaussian:
  mx my A B C o z r g b bx by a2 b2 c2 lo
  where (A, B, C) is the conic (power = 0.5(A dx^2 + C dy^2) + B dx dy), z the depth
  channel, and bx, by the pixel columns and rows [lo, hi] of the bounding box of the
  ellipse where alpha >= 1/255 (half extents sqrt(q cov_xx), sqrt(q cov_yy), q = 2 ln(o /
  (1/255)) + margin bounds its Mahalanobis^2), each span two int16 in the float's bits:
  the compositing clamps them to the tile instead of rounding extents per tile.
  (a2, b2, c2) = -log2(e) (A/2, B, C/2) and lo = log2(o) put the opacity and the change
  of base into the exponent: alpha = o exp(-power) = 2^(a2 dx^2 + c2 dy^2 + b2 dx dy + lo),
  two multiplies fewer per pixel.
* The n visible Gaussians, vis [n] ascending indices, have depth ranks 0..n-1: ``perm``
  [n] maps a rank to the Gaussian's index among all N.  The backward accumulates its
  per-Gaussian sums at the Gaussian's position in vis (n rows, not N, summed in memory
  order).
* Tiles are 16x16 pixels, id = ty * ntx + tx; ``tile_start`` [ntiles+1] offsets into
  ``ids`` (Gaussian indices, in depth order inside each tile), ``slots`` (their
  positions in vis) and ``spans`` (per 8-column half of the tile, the rows to visit).
* Pixel centres are at integer coordinates (K convention); gsplat's are at +0.5, so
  the tile-box arithmetic below adds 0.5 to reproduce gsplat's tile boxes exactly.

Pixel boxes and strips: a Gaussian's alpha is >= 1/255 only inside the ellipse
A dx^2 + 2B dx dy + C dy^2 <= 2 ln(255 o), which lies inside its (opacity-aware, at most
3.33 sigma) box, hence inside its tiles.  The binning goes further: in each 8-column
strip of the image it finds the rows where the (slightly enlarged) ellipse meets the
strip, lists the Gaussian only in tiles where it meets some strip, and gives each
intersection the rows of its two halves; the compositing visits only those half rows
(a sixth fewer intersections and pixel visits than the tile boxes on a driving scene).
Every skipped pixel would have failed the 1/255 test: the per-pixel tests are the exact
ones, so the result is gsplat's.
"""

from __future__ import annotations

import math

import llvmlite.ir as llir
import numpy as np
from numba import njit, prange, types
from numba.core import cgutils
from numba.core.extending import intrinsic

from ._simd import (scalar_only, vabs, vexp2_int, vfold, vlane_rows16, vlanes, vload, vload3, vload16, vmax,
                    vmaxlane, vmin, vrint, vselect, vany, vsplat, vsplat16, vsplat_like, vstore, vstore3,
                    vsum, vsum8)
from ._alloc import CACHE_LINE
from ._vector_width import wide_vectors

F32 = np.float32
ALPHA_THR = np.float32(1.0 / 255.0)
LOG2_ALPHA_THR = np.float32(np.log2(1.0 / 255.0))  # the compositing tests log2(alpha) >= this
ALPHA_MAX = np.float32(0.99)
T_MIN = np.float32(1e-4)
HALF = np.float32(0.5)
ONE = np.float32(1.0)
ZERO = np.float32(0.0)
TS = 16
PK = 16  # floats per packed Gaussian
# columns of a packed row
P_MX, P_MY, P_A, P_B, P_C, P_O, P_Z, P_R, P_G, P_BL, P_BX, P_BY, P_A2, P_B2, P_C2, P_LO = range(16)
NG = 12  # per-Gaussian gradient slots: mx my A B C o z r g b |mx| |my| (the last two with absgrad only)
NCH_POSE = 64  # chunks of the projection VJP, each with its own pose-gradient sum
BV = 64  # Gaussians per block of the projection and its VJP (vectorised over a block)
PREFETCH = 8  # intersections ahead whose packed row the compositing loops prefetch

_OPTS = dict(cache=True, nogil=True, error_model="numpy")
# for the functions the parallel loops call per tile or per Gaussian, which allocate nothing:
# without numba's reference counting.  With it each call increfs and decrefs every array it is
# passed (16 of them per backward tile), atomics on counters both workers share, so their
# cache lines travel between the cores at every call
_NO_NRT = dict(_nrt=False)

NLOG2E = -1.4426950408889634  # -log2(e)
LN255 = math.log(255.0)
T_LO = np.float32(-126.0)
# 2^x ~ 1 + x (E1 + x (E2 + ... x E6)) on [-1/2, 1/2]: a degree-6 fit for the least maximum
# relative error (1e-8 in float64, 1e-7 evaluated in float32: as good as float32 gets)
E1, E2, E3, E4, E5, E6 = (np.float32(v) for v in (0.6931471824645996, 0.2402263730764389, 0.055503472685813904,
                                                  0.00961967371404171, 0.0013393083354458213, 0.00014990888303145766))


def _bitcast(name, src_class, width, dst_type, dst_ir):
    """An intrinsic ``name(x)`` reinterpreting the bits of a ``width``-bit scalar of numba type
    class ``src_class`` as ``dst_type`` (LLVM ``dst_ir``): the exponent tricks of exp2 and log."""
    def typer(typingctx, x):
        if isinstance(x, src_class) and x.bitwidth == width:
            def codegen(context, builder, signature, args):
                return builder.bitcast(args[0], dst_ir)
            return dst_type(x), codegen
        return None
    typer.__name__ = typer.__qualname__ = name
    return intrinsic(typer)


_bits_to_f32 = _bitcast("_bits_to_f32", types.Integer, 32, types.float32, llir.FloatType())
_f32_to_bits = _bitcast("_f32_to_bits", types.Float, 32, types.int32, llir.IntType(32))
_bits_to_f64 = _bitcast("_bits_to_f64", types.Integer, 64, types.float64, llir.DoubleType())
_f64_to_bits = _bitcast("_f64_to_bits", types.Float, 64, types.int64, llir.IntType(64))


def _prefetch_codegen(write):
    """codegen of llvm.prefetch of the address of arr[idx..., 0] (keep in all levels)."""
    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        idx = [context.cast(builder, v, t, types.intp) for v, t in zip(args[1:], signature.args[1:])]
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, idx + [context.get_constant(types.intp, 0)])
        i8p = llir.IntType(8).as_pointer()
        i32 = llir.IntType(32)
        fnty = llir.FunctionType(llir.VoidType(), [i8p, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0")
        builder.call(fn, [builder.bitcast(ptr, i8p), i32(1 if write else 0), i32(3), i32(1)])
        return context.get_dummy_value()
    return codegen


@intrinsic
def _prefetch_row(typingctx, arr, i):
    """Prefetch row i of a 2D array for reading.  The compositing reads the packed rows
    of a tile's Gaussians in a data-dependent order: without it, each row is a cache miss
    that the loop waits for (measured: about a quarter of the forward kernel's time)."""
    return types.void(arr, i), _prefetch_codegen(False)


@intrinsic
def _prefetch_row3_w(typingctx, arr, w, i):
    """Prefetch row (w, i) of a 3D array for writing (the backward's per-Gaussian sums)."""
    return types.void(arr, w, i), _prefetch_codegen(True)


@njit(inline="always")
def exp2_unclamped(t):
    """2^t in float32 for t in [-126, 127] (relative error ~1e-7), branch-free; outside that
    range a meaningless (possibly non-finite) value.  The scalar definition of the compositing
    loops' vector exponentials (vexp2_unclamped, vexp2_clamped; tests compare them).
    2^t = 2^r 2^x with r = rint(t) (exponent bits) and x = t - r in [-1/2, 1/2]
    (polynomial, evaluated as Estrin's scheme: its dependency chain is shorter than
    Horner's, and the compositing loops wait on this chain)."""
    r = np.rint(t)
    x = t - r
    x2 = x * x
    poly = (ONE + E1 * x) + x2 * ((E2 + E3 * x) + x2 * ((E4 + E5 * x) + x2 * E6))
    return poly * _bits_to_f32(np.int32((np.int32(r) + np.int32(127)) << np.int32(23)))


@njit(inline="always")
def vexp2_unclamped(t):
    """exp2_unclamped on the lanes (Vec8 or Vec16) of t: for loops whose selects drop every
    lane outside [-126, 127] and never multiply one into a kept value."""
    r = vrint(t)
    x = t - r
    x2 = x * x
    e0, e1, e2, e3 = vsplat_like(ONE, t), vsplat_like(E1, t), vsplat_like(E2, t), vsplat_like(E3, t)
    e4, e5, e6 = vsplat_like(E4, t), vsplat_like(E5, t), vsplat_like(E6, t)
    poly = (e0 + e1 * x) + x2 * ((e2 + e3 * x) + x2 * ((e4 + e5 * x) + x2 * e6))
    return poly * vexp2_int(r)


@njit(inline="always")
def vexp2_clamped(t):
    """exp2_unclamped on the lanes (Vec8 or Vec16) of t clamped to [-126, 0], the same polynomial
    and exponent bits: finite in every lane (the backward's skipped lanes are dropped by
    selects, but a product with an infinite one would still make a NaN)."""
    return vexp2_unclamped(vmin(vmax(t, vsplat_like(T_LO, t)), vsplat_like(ZERO, t)))


# --------------------------------------------------------------------------- projection


@njit(inline="always")
def _quat_rot(qw, qx, qy, qz):
    qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    w, x, y, z = qw / qn, qx / qn, qy / qn, qz / qn
    return (w, x, y, z, qn,
            1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))


@njit(inline="always")
def _mm3(A, B):
    """A @ B of 3x3 matrices held as row-major 9-tuples (kept in registers, not memory)."""
    return (A[0] * B[0] + A[1] * B[3] + A[2] * B[6], A[0] * B[1] + A[1] * B[4] + A[2] * B[7],
            A[0] * B[2] + A[1] * B[5] + A[2] * B[8],
            A[3] * B[0] + A[4] * B[3] + A[5] * B[6], A[3] * B[1] + A[4] * B[4] + A[5] * B[7],
            A[3] * B[2] + A[4] * B[5] + A[5] * B[8],
            A[6] * B[0] + A[7] * B[3] + A[8] * B[6], A[6] * B[1] + A[7] * B[4] + A[8] * B[7],
            A[6] * B[2] + A[7] * B[5] + A[8] * B[8])


@njit(inline="always")
def _t3(A):
    """Transpose of a row-major 9-tuple (a reordering: no arithmetic)."""
    return (A[0], A[3], A[6], A[1], A[4], A[7], A[2], A[5], A[8])


@njit(inline="always")
def _jw_rows(j00, j02, j11, j12, Wm):
    """Rows a, b of J Wm for the projection Jacobian J = [[j00, 0, j02], [0, j11, j12]]:
    cov2d = (a.a, a.b; a.b, b.b)."""
    return (j00 * Wm[0] + j02 * Wm[6], j00 * Wm[1] + j02 * Wm[7], j00 * Wm[2] + j02 * Wm[8],
            j11 * Wm[3] + j12 * Wm[6], j11 * Wm[4] + j12 * Wm[7], j11 * Wm[5] + j12 * Wm[8])


@njit(inline="always")
def _ray_limits(W, H, fx, fy, cx, cy):
    """Limits (x/z right, left, y/z down, up) of the ray the EWA Jacobian is evaluated at:
    the image's extent plus 30 % of its half-width on each side, as gsplat (whose
    principal point is ours + 0.5)."""
    tanx = 0.5 * W / fx
    tany = 0.5 * H / fy
    return ((W - (cx + 0.5)) / fx + 0.3 * tanx, (cx + 0.5) / fx + 0.3 * tanx,
            (H - (cy + 0.5)) / fy + 0.3 * tany, (cy + 0.5) / fy + 0.3 * tany)


@njit(inline="always")
def _ewa_cov2d(x, y, z, Wm, fx, fy, lxp, lxn, lyp, lyn):
    """EWA 2D covariance (before the low-pass) of the camera-frame point (x, y, z) whose
    camera-frame factor is Wm (cov_cam = Wm Wm^T); the Jacobian's ray is clamped to the
    limits lxp, lxn, lyp, lyn (1.3x the field of view, as gsplat).  Returns rz = 1/z, the
    clamped tx, ty, the Jacobian entries j00, j02, j11, j12, the rows a, b of J Wm and
    cov2d = (c00, c01, c11)."""
    rz = 1.0 / z
    tx = z * min(lxp, max(-lxn, x * rz))
    ty = z * min(lyp, max(-lyn, y * rz))
    j00 = fx * rz
    j02 = -fx * tx * rz * rz
    j11 = fy * rz
    j12 = -fy * ty * rz * rz
    a0, a1, a2, b0, b1, b2 = _jw_rows(j00, j02, j11, j12, Wm)
    c00 = a0 * a0 + a1 * a1 + a2 * a2
    c01 = a0 * b0 + a1 * b1 + a2 * b2
    c11 = b0 * b0 + b1 * b1 + b2 * b2
    return rz, tx, ty, j00, j02, j11, j12, a0, a1, a2, b0, b1, b2, c00, c01, c11


# planes of the per-block scratch of the projection and its VJP (float64, BV lanes each): the
# Gaussians' inputs first (shared), then each kernel's own
(G_M0, G_M1, G_M2, G_QW, G_QX, G_QY, G_QZ, G_S0, G_S1, G_S2, G_O) = range(11)
(P_OX, P_OY, P_OZ, P_ORZ, P_OC00, P_OC01, P_OC11, P_ODET, P_OOP, P_OOK, P_ORX, P_ORY) = range(11, 23)
NPP = 23


@njit(inline="always")
def _gather_inputs(sc, j, i, means, quats, scales, opac):
    """Lane j of the input planes from Gaussian i (one load at a time: see scalar_only)."""
    i = scalar_only(i)
    sc[G_M0 * BV + j] = means[i, 0]
    sc[G_M1 * BV + j] = means[i, 1]
    sc[G_M2 * BV + j] = means[i, 2]
    sc[G_QW * BV + j] = quats[i, 0]
    sc[G_QX * BV + j] = quats[i, 1]
    sc[G_QY * BV + j] = quats[i, 2]
    sc[G_QZ * BV + j] = quats[i, 3]
    sc[G_S0 * BV + j] = scales[i, 0]
    sc[G_S1 * BV + j] = scales[i, 1]
    sc[G_S2 * BV + j] = scales[i, 2]
    sc[G_O * BV + j] = opac[i]


@njit(inline="always")
def _camera_frame(sc, j, R, t0c, t1c, t2c):
    """Lane j: the mean mu, its camera-frame point (x, y, z), the unit quaternion (w, x, y, z),
    its norm, its rotation matrix q00..q22 and the scales s (a flat tuple: numba's parfor
    analysis rejects tuples nested in the result); _factor gives M and Wm from them."""
    mu0, mu1, mu2 = sc[G_M0 * BV + j], sc[G_M1 * BV + j], sc[G_M2 * BV + j]
    x = R[0] * mu0 + R[1] * mu1 + R[2] * mu2 + t0c
    y = R[3] * mu0 + R[4] * mu1 + R[5] * mu2 + t1c
    z = R[6] * mu0 + R[7] * mu1 + R[8] * mu2 + t2c
    qw, qx, qy, qz, qn, q00, q01, q02, q10, q11, q12, q20, q21, q22 = _quat_rot(
        sc[G_QW * BV + j], sc[G_QX * BV + j], sc[G_QY * BV + j], sc[G_QZ * BV + j])
    return (mu0, mu1, mu2, x, y, z, qw, qx, qy, qz, qn, q00, q01, q02, q10, q11, q12, q20, q21, q22,
            sc[G_S0 * BV + j], sc[G_S1 * BV + j], sc[G_S2 * BV + j])


@njit(inline="always")
def _factor(q00, q01, q02, q10, q11, q12, q20, q21, q22, s0, s1, s2):
    """M = Q diag(s), row-major 9-tuple: cov = M M^T."""
    return (q00 * s0, q01 * s1, q02 * s2, q10 * s0, q11 * s1, q12 * s2, q20 * s0, q21 * s1, q22 * s2)


@njit(parallel=True, **_OPTS)
def project_nograd(means, quats, scales, opac_in, Rcw, tcw, fx, fy, cx, cy, W, H, near, far, antialiased,
                   colors, rows, radii):
    """EWA projection of all N Gaussians (float64 inside, float32 out) into rows [N,PK]
    (layout of the module doc; colour columns copied from colors [N,3] unless it has no
    rows, zero for culled Gaussians except the depth) and radii [N,2] int32 (0 = culled).
    Rcw [3,3], tcw [3] float64.

    Blocks of BV Gaussians: the 3D -> 2D covariance runs branch-free over a block (LLVM
    vectorises it, as in project_bwd); the culling tests, the extents and the row writes
    follow per Gaussian."""
    n = means.shape[0]
    lxp, lxn, lyp, lyn = _ray_limits(W, H, fx, fy, cx, cy)
    R = (Rcw[0, 0], Rcw[0, 1], Rcw[0, 2], Rcw[1, 0], Rcw[1, 1], Rcw[1, 2], Rcw[2, 0], Rcw[2, 1], Rcw[2, 2])
    t0c, t1c, t2c = tcw[0], tcw[1], tcw[2]
    nblk = (n + BV - 1) // BV
    for blk in prange(nblk):
        wide_vectors()  # the block loops 8 float64 lanes wide where the CPU has them
        sc = np.empty(NPP * BV, np.float64)
        rv = np.empty(10 * BV, np.float32)  # float32 row values per lane
        sp = np.empty(4 * BV, np.int32)  # pixel spans per lane
        b0 = blk * BV
        nb = min(BV, n - b0)
        for j in range(nb):
            _gather_inputs(sc, j, b0 + j, means, quats, scales, opac_in)
        for j in range(nb):  # branch-free: vectorised
            (_, _, _, x, y, z, _, _, _, _, _, q00, q01, q02, q10, q11, q12, q20, q21, q22, s0, s1,
             s2) = _camera_frame(sc, j, R, t0c, t1c, t2c)
            Wm = _mm3(R, _factor(q00, q01, q02, q10, q11, q12, q20, q21, q22, s0, s1, s2))  # cov_cam = Wm Wm^T
            rz, _, _, _, _, _, _, _, _, _, _, _, _, c00, c01, c11 = _ewa_cov2d(x, y, z, Wm, fx, fy, lxp, lxn, lyp,
                                                                               lyn)
            det_orig = c00 * c11 - c01 * c01
            c00 += 0.3
            c11 += 0.3
            det = c00 * c11 - c01 * c01
            o = sc[G_O * BV + j]
            ratio = det_orig / det
            o = (o * math.sqrt(ratio if ratio > 0.0 else 0.0)) if antialiased else o
            ok = (z >= near) & (z <= far) & (det > 0) & (o >= 1.0 / 255.0)
            sc[P_OX * BV + j] = x
            sc[P_OY * BV + j] = y
            sc[P_OZ * BV + j] = z
            sc[P_ORZ * BV + j] = rz
            sc[P_OC00 * BV + j] = c00
            sc[P_OC01 * BV + j] = c01
            sc[P_OC11 * BV + j] = c11
            sc[P_ODET * BV + j] = det
            sc[P_OOP * BV + j] = o
            sc[P_OOK * BV + j] = 1.0 if ok else 0.0
        for j in range(nb):  # extents and row values, branch-free: vectorised
            x, y, rz = sc[P_OX * BV + j], sc[P_OY * BV + j], sc[P_ORZ * BV + j]
            c00, c01, c11, det = sc[P_OC00 * BV + j], sc[P_OC01 * BV + j], sc[P_OC11 * BV + j], sc[P_ODET * BV + j]
            o = sc[P_OOP * BV + j]
            ln255o = _log_ge1(o * 255.0)  # o >= 1/255 where it counts
            ext = min(3.33, math.sqrt(2.0 * ln255o))
            rx = np.ceil(ext * math.sqrt(c00))
            ry = np.ceil(ext * math.sqrt(c11))
            u = fx * x * rz + cx
            v = fy * y * rz + cy
            keep = ((sc[P_OOK * BV + j] != 0.0) & ((rx > 0) | (ry > 0)) & (u + 0.5 + rx > 0) & (u + 0.5 - rx < W)
                    & (v + 0.5 + ry > 0) & (v + 0.5 - ry < H))
            sc[P_OOK * BV + j] = 1.0 if keep else 0.0
            sc[P_ORX * BV + j] = rx
            sc[P_ORY * BV + j] = ry
            (rv[0 * BV + j], rv[1 * BV + j], rv[2 * BV + j], rv[3 * BV + j], rv[4 * BV + j], rv[5 * BV + j],
             rv[6 * BV + j], rv[7 * BV + j], rv[8 * BV + j], rv[9 * BV + j], sp[0 * BV + j], sp[1 * BV + j],
             sp[2 * BV + j], sp[3 * BV + j]) = _row_values(u, v, c11 / det, -c01 / det, c00 / det, o, ln255o)
        for j in range(nb):
            i = b0 + j
            for c in range(PK):
                rows[i, c] = ZERO
            rows[i, P_Z] = sc[P_OZ * BV + j]
            radii[i, 0] = 0
            radii[i, 1] = 0
            if sc[P_OOK * BV + j] == 0.0:
                continue
            _store_row(rows, i, (rv[0 * BV + j], rv[1 * BV + j], rv[2 * BV + j], rv[3 * BV + j], rv[4 * BV + j],
                                 rv[5 * BV + j], rv[6 * BV + j], rv[7 * BV + j], rv[8 * BV + j], rv[9 * BV + j],
                                 sp[0 * BV + j], sp[1 * BV + j], sp[2 * BV + j], sp[3 * BV + j]))
            if colors.shape[0]:
                rows[i, P_R] = colors[i, 0]
                rows[i, P_G] = colors[i, 1]
                rows[i, P_BL] = colors[i, 2]
            radii[i, 0] = np.int32(sc[P_ORX * BV + j])
            radii[i, 1] = np.int32(sc[P_ORY * BV + j])


@njit(inline="always")
def _log_ge1(x):
    """Natural log of a float64 x >= 1 (finite), branch-free so that loops vectorise (numba's
    math.log is a libm call): x = 2^e m, m in [sqrt(1/2), sqrt(2)), log m = 2 atanh(s) with
    s = (m - 1) / (m + 1), |s| < 0.172, summed to s^19 (relative error < 1e-16)."""
    b = _f64_to_bits(x)
    m = _bits_to_f64((b & 0x000FFFFFFFFFFFFF) | 0x3FF0000000000000)  # [1, 2)
    # the biased exponent as a float64 without an int64 -> float64 conversion (none in AVX2)
    e = _bits_to_f64((b >> 52) | 0x4330000000000000) - (4503599627370496.0 + 1023.0)
    big = m > 1.4142135623730951
    m = m * 0.5 if big else m
    e = e + 1.0 if big else e
    s = (m - 1.0) / (m + 1.0)
    z = s * s
    poly = 1.0 + z * (1.0 / 3 + z * (1.0 / 5 + z * (1.0 / 7 + z * (1.0 / 9 + z * (1.0 / 11 + z * (
        1.0 / 13 + z * (1.0 / 15 + z * (1.0 / 17 + z * (1.0 / 19)))))))))
    return e * 0.6931471805599453 + 2.0 * s * poly


@njit(inline="always")
def _row_values(u, v, A64, B64, C64, o64, ln255o):
    """What a row holds besides the depth and colour, branch-free: the float32 conic, opacity,
    exponent coefficients and the pixel spans (int32) of the ellipse's box (computed from
    the float32 conic the compositing uses; ln255o = ln(255 o64) only sizes it, with a
    margin).  Returns (mx, my, A, B, C, o, a2, b2, c2, lo, c0, c1, r0, r1)."""
    A = np.float32(A64)
    B = np.float32(B64)
    C = np.float32(C64)
    o = np.float32(o64)
    detc = A * C - B * B
    q = np.float32(2.0 * ln255o) * np.float32(1.001) + np.float32(0.05)  # margin: superset of alpha >= 1/255
    q = q if o >= ALPHA_THR else np.float32(0.0)
    pd = (A > 0) & (detc > 0)  # else degenerate: no pruning inside the tile
    # half extents of the ellipse: sqrt(q cov_xx), sqrt(q cov_yy) (not finite when degenerate)
    c0, c1 = _pixel_span(np.float32(u), np.sqrt(q * C / detc))
    r0, r1 = _pixel_span(np.float32(v), np.sqrt(q * A / detc))
    return (np.float32(u), np.float32(v), A, B, C, o, np.float32(A64 * (0.5 * NLOG2E)), np.float32(B64 * NLOG2E),
            np.float32(C64 * (0.5 * NLOG2E)), np.float32((ln255o - LN255) * -NLOG2E),  # the last: log2(o)
            c0 if pd else SPAN_LO, c1 if pd else SPAN_HI, r0 if pd else SPAN_LO, r1 if pd else SPAN_HI)


@njit(inline="always")
def _store_row(rows, i, vals):
    """Row i from _row_values' tuple (the spans packed two to a float)."""
    (rows[i, P_MX], rows[i, P_MY], rows[i, P_A], rows[i, P_B], rows[i, P_C], rows[i, P_O], rows[i, P_A2],
     rows[i, P_B2], rows[i, P_C2], rows[i, P_LO], c0, c1, r0, r1) = vals
    rows[i, P_BX] = _pack_span(c0, c1)
    rows[i, P_BY] = _pack_span(r0, r1)


@njit(inline="always")
def _write_row(rows, i, u, v, A64, B64, C64, o64, ln255o):
    """Means, conic, opacity, pixel box and the exponent's coefficients of row i."""
    _store_row(rows, i, _row_values(u, v, A64, B64, C64, o64, ln255o))


SPAN_LO = np.int32(-1)  # pixel boxes are stored clamped to [SPAN_LO, SPAN_HI] (int16; images narrower than 32767)
SPAN_HI = np.int32(32767)
_F_LO = np.float32(-2.0)
_F_HI = np.float32(40000.0)


@njit(inline="always")
def _pixel_span(c, e):
    """Pixel indices [ceil(c - e), floor(c + e)] (float32 arithmetic, as the compositing
    once computed them per tile), clamped to [SPAN_LO, SPAN_HI]: inside any tile of an
    image narrower than SPAN_HI the same span."""
    lo = np.int32(np.ceil(min(max(c - e, _F_LO), _F_HI)))  # int32: a vector conversion in AVX2
    hi = np.int32(np.floor(min(max(c + e, _F_LO), _F_HI)))
    return min(max(lo, SPAN_LO), SPAN_HI), min(max(hi, SPAN_LO), SPAN_HI)


@njit(inline="always")
def _pack_span(lo, hi):
    """Two int16 (lo, hi) in the bits of one float32 (a slot of the row)."""
    return _bits_to_f32(np.int32((hi << 16) | (lo & 0xFFFF)))


@njit(inline="always")
def _unpack_span(f):
    b = np.int64(_f32_to_bits(f))  # sign-extended: the high half is b >> 16
    return ((b & 0xFFFF) ^ 0x8000) - 0x8000, b >> 16


@njit(parallel=True, **_OPTS)
def rows_from_projection(xy, conic, opac, depth, rows):
    """rows [N,PK] from separate projected values (xy [N,2], conic [N,3], opac [N], depth
    [N]), as project_nograd writes them; colour columns zero."""
    for i in prange(xy.shape[0]):
        for c in range(PK):
            rows[i, c] = ZERO
        o = np.float64(opac[i])
        _write_row(rows, i, xy[i, 0], xy[i, 1], conic[i, 0], conic[i, 1], conic[i, 2], o,
                   math.log(o * 255.0) if o > 0 else -200.0)
        rows[i, P_Z] = depth[i]


# the VJP's own planes (after the shared input planes G_*)
(V_VU, V_VV, V_GA, V_GB, V_GC, V_VO, V_VZ, V_LIVE, V_GM0, V_GM1, V_GM2, V_GQ0, V_GQ1, V_GQ2, V_GQ3, V_GS0, V_GS1,
 V_GS2, V_GO) = range(11, 30)
NVP = 30


@njit(inline="always")
def _sel(c, a):
    """a where c else 0.0, as a select (no branch): the lanes of a culled or occluded
    Gaussian may hold inf or nan."""
    return a if c else 0.0


@njit(inline="always")
def _gap(vis, k, N):
    """[a, b): the indices of the culled Gaussians between vis[k-1] and vis[k] (k = n: after
    the last visible one).  The gradient kernels zero those rows themselves, so that the
    outputs need no zeroing pass (vis [n] ascending)."""
    a = vis[k - 1] + 1 if k > 0 else 0
    b = vis[k] if k < vis.shape[0] else N
    return a, b


@njit(inline="always")
def _zero_proj_grads(g_means, g_quats, g_scales, g_opac, a, b):
    for i in range(a, b):
        for c in range(3):
            g_means[i, c] = 0.0
            g_scales[i, c] = 0.0
        for c in range(4):
            g_quats[i, c] = 0.0
        g_opac[i] = 0.0


@njit(parallel=True, fastmath={"reassoc", "contract", "nsz"}, **_OPTS)
def project_bwd(means, quats, scales, opac_in, Rcw, tcw, fx, fy, cx, cy, W, H, antialiased, vis,
                v_xy, v_geom, g_means, g_quats, g_scales, g_opac, g_pose):
    """VJP of the projection of the visible Gaussians vis [n] (ascending indices into the
    N inputs), float64 inside.  v_xy [N,2] is dL/dmeans2d, v_geom [N,5] dL/d(A, B, C,
    opacity, z).  Writes rows vis of g_means [N,3], g_quats [N,4], g_scales [N,3], g_opac
    [N] (float32; the other rows are zeroed here, those with a zero v get zeros too) and
    per-chunk pose sums g_pose [NCH_POSE,12] (dL/dR row-major, then dL/dt; sum them).

    Blocks of BV Gaussians: their inputs are gathered into one flat scratch array, the
    VJP runs branch-free over the block's lanes (so LLVM vectorises it: 4 float64 lanes,
    about a quarter of the scalar instructions), and the results are scattered back."""
    n = vis.shape[0]
    N = g_means.shape[0]
    nch = NCH_POSE
    R = (Rcw[0, 0], Rcw[0, 1], Rcw[0, 2], Rcw[1, 0], Rcw[1, 1], Rcw[1, 2], Rcw[2, 0], Rcw[2, 1], Rcw[2, 2])
    lxp, lxn, lyp, lyn = _ray_limits(W, H, fx, fy, cx, cy)
    Rt = _t3(R)
    t0c, t1c, t2c = tcw[0], tcw[1], tcw[2]
    for ch in prange(nch):
        sc = np.empty(NVP * BV, np.float64)
        dR0 = dR1 = dR2 = dR3 = dR4 = dR5 = dR6 = dR7 = dR8 = 0.0
        dt0 = dt1 = dt2 = 0.0
        lo = ch * n // nch
        hi = (ch + 1) * n // nch
        for b0 in range(lo, hi, BV):
            nb = min(BV, hi - b0)
            for j in range(nb):
                i = vis[b0 + j]
                _gather_inputs(sc, j, i, means, quats, scales, opac_in)
                sc[V_VU * BV + j] = v_xy[i, 0]
                sc[V_VV * BV + j] = v_xy[i, 1]
                sc[V_GA * BV + j] = v_geom[i, 0]
                sc[V_GB * BV + j] = v_geom[i, 1]
                sc[V_GC * BV + j] = v_geom[i, 2]
                sc[V_VO * BV + j] = v_geom[i, 3]
                sc[V_VZ * BV + j] = v_geom[i, 4]
                live = (v_xy[i, 0] != 0) | (v_xy[i, 1] != 0) | (v_geom[i, 0] != 0) | (v_geom[i, 1] != 0) \
                    | (v_geom[i, 2] != 0) | (v_geom[i, 3] != 0) | (v_geom[i, 4] != 0)
                sc[V_LIVE * BV + j] = 1.0 if live else 0.0
            for j in range(nb):  # branch-free: vectorised
                live = sc[V_LIVE * BV + j] != 0.0
                (mu0, mu1, mu2, x, y, z, qw, qx, qy, qz, qn, q00, q01, q02, q10, q11, q12, q20, q21, q22, s0, s1,
                 s2) = _camera_frame(sc, j, R, t0c, t1c, t2c)
                M = _factor(q00, q01, q02, q10, q11, q12, q20, q21, q22, s0, s1, s2)
                Wm = _mm3(R, M)  # cov_cam = Wm Wm^T
                rz, tx, ty, j00, j02, j11, j12, a0, a1, a2, b0_, b1, b2, c00, c01, c11 = _ewa_cov2d(
                    x, y, z, Wm, fx, fy, lxp, lxn, lyp, lyn)
                ux = x * rz
                uy = y * rz
                clx = (ux < -lxn) | (ux > lxp)  # clamped: tx, ty do not depend on x, y
                cly = (uy < -lyn) | (uy > lyp)
                c00b = c00 + 0.3
                c11b = c11 + 0.3
                det = c00b * c11b - c01 * c01
                X00, X01, X11 = c11b / det, -c01 / det, c00b / det
                o = sc[G_O * BV + j]
                vo = sc[V_VO * BV + j]
                # conic = inv(cov2d_blur): dL/dCov = -X G X, G symmetric with G01 = vB / 2
                G00 = sc[V_GA * BV + j]
                G01 = 0.5 * sc[V_GB * BV + j]
                G11 = sc[V_GC * BV + j]
                P00 = G00 * X00 + G01 * X01
                P01 = G00 * X01 + G01 * X11
                P10 = G01 * X00 + G11 * X01
                P11 = G01 * X01 + G11 * X11
                vc00 = -(X00 * P00 + X01 * P10)
                vc01 = -(X00 * P01 + X01 * P11) * 2.0  # c01 fills both off-diagonals
                vc11 = -(X01 * P01 + X11 * P11)
                # antialiased: o_eff = o sqrt(det_orig / det), computed either way and selected
                det_orig = c00 * c11 - c01 * c01
                ratio = det_orig / det
                pos = antialiased & (ratio > 0)
                comp = math.sqrt(ratio if pos else 1.0)
                vr = vo * o * 0.5 / comp
                inv_det2 = 1.0 / (det * det)
                vc00 += _sel(pos, vr * (c11 * det - det_orig * c11b) * inv_det2)
                vc11 += _sel(pos, vr * (c00 * det - det_orig * c00b) * inv_det2)
                vc01 += _sel(pos, vr * (-2.0 * c01 * (det - det_orig)) * inv_det2)
                g_o = (vo * comp if pos else 0.0) if antialiased else vo
                va0 = 2.0 * vc00 * a0 + vc01 * b0_
                va1 = 2.0 * vc00 * a1 + vc01 * b1
                va2 = 2.0 * vc00 * a2 + vc01 * b2
                vb0 = 2.0 * vc11 * b0_ + vc01 * a0
                vb1 = 2.0 * vc11 * b1 + vc01 * a1
                vb2 = 2.0 * vc11 * b2 + vc01 * a2
                vj00 = va0 * Wm[0] + va1 * Wm[1] + va2 * Wm[2]
                vj02 = va0 * Wm[6] + va1 * Wm[7] + va2 * Wm[8]
                vj11 = vb0 * Wm[3] + vb1 * Wm[4] + vb2 * Wm[5]
                vj12 = vb0 * Wm[6] + vb1 * Wm[7] + vb2 * Wm[8]
                vW = (j00 * va0, j00 * va1, j00 * va2, j11 * vb0, j11 * vb1, j11 * vb2,
                      j02 * va0 + j12 * vb0, j02 * va1 + j12 * vb1, j02 * va2 + j12 * vb2)
                # J -> (x, y, z); a clamped ray (tx = z L) makes J02 = -fx L / z
                rz2 = rz * rz
                vz = -fx * rz2 * vj00 - fy * rz2 * vj11
                vz += (fx * (tx * rz) * rz2 * vj02) if clx else (2.0 * fx * x * rz2 * rz * vj02)
                vz += (fy * (ty * rz) * rz2 * vj12) if cly else (2.0 * fy * y * rz2 * rz * vj12)
                vx = 0.0 if clx else -fx * rz2 * vj02
                vy = 0.0 if cly else -fy * rz2 * vj12
                # means2d and the depth channel
                vu = sc[V_VU * BV + j]
                vv = sc[V_VV * BV + j]
                vx += fx * rz * vu
                vy += fy * rz * vv
                vz += -fx * x * rz2 * vu - fy * y * rz2 * vv + sc[V_VZ * BV + j]
                # p = R mu + t
                sc[V_GM0 * BV + j] = _sel(live, R[0] * vx + R[3] * vy + R[6] * vz)
                sc[V_GM1 * BV + j] = _sel(live, R[1] * vx + R[4] * vy + R[7] * vz)
                sc[V_GM2 * BV + j] = _sel(live, R[2] * vx + R[5] * vy + R[8] * vz)
                sc[V_GO * BV + j] = _sel(live, g_o)
                # W = R M: dR += vp mu^T + vW M^T, dM = R^T vW
                vWM = _mm3(vW, _t3(M))
                dR0 += _sel(live, vx * mu0 + vWM[0])
                dR1 += _sel(live, vx * mu1 + vWM[1])
                dR2 += _sel(live, vx * mu2 + vWM[2])
                dR3 += _sel(live, vy * mu0 + vWM[3])
                dR4 += _sel(live, vy * mu1 + vWM[4])
                dR5 += _sel(live, vy * mu2 + vWM[5])
                dR6 += _sel(live, vz * mu0 + vWM[6])
                dR7 += _sel(live, vz * mu1 + vWM[7])
                dR8 += _sel(live, vz * mu2 + vWM[8])
                dt0 += _sel(live, vx)
                dt1 += _sel(live, vy)
                dt2 += _sel(live, vz)
                vM = _mm3(Rt, vW)
                # M = Rq diag(s)
                sc[V_GS0 * BV + j] = _sel(live, vM[0] * q00 + vM[3] * q10 + vM[6] * q20)
                sc[V_GS1 * BV + j] = _sel(live, vM[1] * q01 + vM[4] * q11 + vM[7] * q21)
                sc[V_GS2 * BV + j] = _sel(live, vM[2] * q02 + vM[5] * q12 + vM[8] * q22)
                G_00, G_01, G_02 = vM[0] * s0, vM[1] * s1, vM[2] * s2
                G_10, G_11, G_12 = vM[3] * s0, vM[4] * s1, vM[5] * s2
                G_20, G_21, G_22 = vM[6] * s0, vM[7] * s1, vM[8] * s2
                w, xq, yq, zq = qw, qx, qy, qz
                vqw = 2.0 * (-zq * G_01 + yq * G_02 + zq * G_10 - xq * G_12 - yq * G_20 + xq * G_21)
                vqx = 2.0 * (yq * G_01 + zq * G_02 + yq * G_10 - 2.0 * xq * G_11 - w * G_12 + zq * G_20 + w * G_21
                             - 2.0 * xq * G_22)
                vqy = 2.0 * (-2.0 * yq * G_00 + xq * G_01 + w * G_02 + xq * G_10 + zq * G_12 - w * G_20 + zq * G_21
                             - 2.0 * yq * G_22)
                vqz = 2.0 * (-2.0 * zq * G_00 - w * G_01 + xq * G_02 + w * G_10 - 2.0 * zq * G_11 + yq * G_12
                             + xq * G_20 + yq * G_21)
                dot = w * vqw + xq * vqx + yq * vqy + zq * vqz
                sc[V_GQ0 * BV + j] = _sel(live, (vqw - w * dot) / qn)
                sc[V_GQ1 * BV + j] = _sel(live, (vqx - xq * dot) / qn)
                sc[V_GQ2 * BV + j] = _sel(live, (vqy - yq * dot) / qn)
                sc[V_GQ3 * BV + j] = _sel(live, (vqz - zq * dot) / qn)
            for j in range(nb):
                ga, gb = _gap(vis, b0 + j, N)
                _zero_proj_grads(g_means, g_quats, g_scales, g_opac, ga, gb)
                i = vis[b0 + j]
                g_means[i, 0] = sc[V_GM0 * BV + j]
                g_means[i, 1] = sc[V_GM1 * BV + j]
                g_means[i, 2] = sc[V_GM2 * BV + j]
                g_quats[i, 0] = sc[V_GQ0 * BV + j]
                g_quats[i, 1] = sc[V_GQ1 * BV + j]
                g_quats[i, 2] = sc[V_GQ2 * BV + j]
                g_quats[i, 3] = sc[V_GQ3 * BV + j]
                g_scales[i, 0] = sc[V_GS0 * BV + j]
                g_scales[i, 1] = sc[V_GS1 * BV + j]
                g_scales[i, 2] = sc[V_GS2 * BV + j]
                g_opac[i] = sc[V_GO * BV + j]
        if ch == nch - 1:
            ga, gb = _gap(vis, n, N)
            _zero_proj_grads(g_means, g_quats, g_scales, g_opac, ga, gb)
        g_pose[ch, 0] = dR0
        g_pose[ch, 1] = dR1
        g_pose[ch, 2] = dR2
        g_pose[ch, 3] = dR3
        g_pose[ch, 4] = dR4
        g_pose[ch, 5] = dR5
        g_pose[ch, 6] = dR6
        g_pose[ch, 7] = dR7
        g_pose[ch, 8] = dR8
        g_pose[ch, 9] = dt0
        g_pose[ch, 10] = dt1
        g_pose[ch, 11] = dt2


# --------------------------------------------------------------------------- binning


RADIX_MAX_BITS = 13  # widest digit: 8192 buckets (32 KiB of int32 counts per chunk, L1-resident)
SORT_MIN_PER_CHUNK = 65536  # fewer keys per worker sort faster in one chunk, with no parallel regions


@njit(inline="always")
def _radix_digits(keys):
    """(passes, digit bits) for keys [n]: only the bits below the highest one in which the
    smallest and largest key differ take part (the ones above are common to every key:
    depths of 5-80 m differ in the low 26 of their float bits, two passes of 13 instead of
    three of 11), split into as few digits of at most RADIX_MAX_BITS as cover them."""
    lo = keys[0]
    hi = keys[0]
    for i in range(keys.shape[0]):  # vectorised
        lo = min(lo, keys[i])
        hi = max(hi, keys[i])
    x = np.uint64(lo ^ hi)
    nbits = 0
    while x:
        x >>= np.uint64(1)
        nbits += 1
    passes = (nbits + RADIX_MAX_BITS - 1) // RADIX_MAX_BITS
    return passes, (nbits + passes - 1) // passes if passes else 0


@njit(inline="always")
def _digit_histogram(k, sh, mask, a, b, h):
    """h [bins] = counts of the digits (k >> sh) & mask of k[a:b]."""
    for d in range(h.shape[0]):
        h[d] = 0
    for i in range(a, b):
        h[(k[i] >> sh) & mask] += 1


@njit(inline="always")
def _digit_scatter(k, idx, sh, mask, a, b, h, ktmp, itmp, first, last):
    """Move k[a:b] and idx[a:b] (on the first pass idx[i] = i, not read; on the last the
    keys are not moved), in order, to the next free slots h of their digits."""
    for i in range(a, b):
        d = (k[i] >> sh) & mask
        q = h[d]
        h[d] = q + 1
        itmp[q] = np.int32(i) if first else idx[i]
        if not last:
            ktmp[q] = k[i]


@njit(inline="always")
def _bucket_offsets(off):
    """Per-chunk counts off [nc, bins] -> each chunk's first slot per bucket, bucket-major,
    chunk-minor (so equal keys keep their order across chunks)."""
    acc = 0
    for d in range(off.shape[1]):
        for c in range(off.shape[0]):
            v = off[c, d]
            off[c, d] = acc
            acc += v


@njit(**_OPTS)
def radix_argsort_u32(keys, nchunks=1):
    """Stable LSD radix argsort of uint32 keys [n] -> int32 [n], over the bits in which they
    differ (see _radix_digits: at most three passes), in parallel over up to nchunks
    contiguous chunks of at least SORT_MIN_PER_CHUNK keys (_radix_sort_chunks), else in
    one (_radix_sort_one: not a parallel kernel, whose loops numba compiles slower)."""
    n = keys.shape[0]
    if n == 0:
        return np.empty(0, np.int32)
    passes, bits = _radix_digits(keys)
    if passes == 0:  # all keys equal
        return np.arange(n).astype(np.int32)
    nc = max(1, min(nchunks, n // SORT_MIN_PER_CHUNK))
    if nc == 1:
        return _radix_sort_one(keys, passes, bits)
    return _radix_sort_chunks(keys, passes, bits, nc)


@njit(**_OPTS)
def _radix_sort_one(keys, passes, bits):
    """radix_argsort_u32 in one chunk: the passes' histograms from one read of the keys."""
    n = keys.shape[0]
    mask = np.uint32((1 << bits) - 1)
    # int32 counts: 32 KiB per 13-bit histogram, inside the L1 cache
    hist = np.zeros((3, 1 << bits), np.int32)
    s1, s2 = np.uint32(bits), np.uint32(2 * bits)
    if passes == 3:
        for i in range(n):
            kk = keys[i]
            hist[0, kk & mask] += 1
            hist[1, (kk >> s1) & mask] += 1
            hist[2, (kk >> s2) & mask] += 1
    else:  # a second pass's counts are harmless when there is one
        for i in range(n):
            kk = keys[i]
            hist[0, kk & mask] += 1
            hist[1, (kk >> s1) & mask] += 1
    for q in range(passes):
        _bucket_offsets(hist[q:q + 1])
    idx, ka = np.empty(n, np.int32), np.empty(n, np.uint32)
    if passes == 1:  # the flags are constants at each call: the scatter loops specialise
        _digit_scatter(keys, idx, np.uint32(0), mask, 0, n, hist[0], ka, idx, True, True)
        return idx
    ia = np.empty(n, np.int32)
    _digit_scatter(keys, idx, np.uint32(0), mask, 0, n, hist[0], ka, ia, True, False)
    if passes == 3:
        kb = np.empty(n, np.uint32)
        _digit_scatter(ka, ia, s1, mask, 0, n, hist[1], kb, idx, False, False)
        _digit_scatter(kb, idx, s2, mask, 0, n, hist[2], ka, ia, False, True)
        return ia
    _digit_scatter(ka, ia, s1, mask, 0, n, hist[1], ka, idx, False, True)
    return idx


@njit(parallel=True, **_OPTS)
def _radix_sort_chunks(keys, passes, bits, nc):
    """radix_argsort_u32 over nc chunks: each histograms its keys, every chunk's share of a
    bucket is placed in bucket-major, chunk-minor order, and each chunk scatters its keys
    into its shares."""
    n = keys.shape[0]
    mask = np.uint32((1 << bits) - 1)
    idx, tmp = np.empty(n, np.int32), np.empty(n, np.int32)
    k, ktmp = keys, np.empty(n, np.uint32)
    off = np.empty((nc, 1 << bits), np.int32)
    for q in range(passes):
        sh = np.uint32(q * bits)
        for c in prange(nc):
            _digit_histogram(k, sh, mask, c * n // nc, (c + 1) * n // nc, off[c])
        _bucket_offsets(off)
        for c in prange(nc):
            _digit_scatter(k, idx, sh, mask, c * n // nc, (c + 1) * n // nc, off[c], ktmp, tmp, q == 0,
                           q == passes - 1)
        idx, tmp = tmp, idx
        k, ktmp = ktmp, (np.empty(n, np.uint32) if q == 0 else k)
    return idx


@njit(inline="always")
def _tile_rect(mx, my, rx, ry, ntx, nty):
    """Tile box (x0, x1, y0, y1), [x0,x1) x [y0,y1), as float32 integers, of a Gaussian at
    (mx, my) (float32, as the compositing reads them) with pixel radii (rx, ry), as
    gsplat's isect_tiles (its pixel centres are ours + 0.5); empty when culled.  Branch-free
    float arithmetic (the division by the tile size is exact), so that the loop over
    Gaussians vectorises."""
    inv = np.float32(1.0 / TS)
    gx = (mx + HALF) * inv
    gy = (my + HALF) * inv
    trx = np.float32(rx) * inv
    try_ = np.float32(ry) * inv
    fx, fy = np.float32(ntx), np.float32(nty)
    x0 = min(max(ZERO, np.floor(gx - trx)), fx)
    x1 = min(max(ZERO, np.ceil(gx + trx)), fx)
    y0 = min(max(ZERO, np.floor(gy - try_)), fy)
    y1 = min(max(ZERO, np.ceil(gy + try_)), fy)
    ok = (rx > 0) & (ry > 0)
    return (x0 if ok else ZERO), (x1 if ok else ZERO), (y0 if ok else ZERO), (y1 if ok else ZERO)


STRIP_SCALE = np.float32(1.001)  # the strips' margin in log2 units, as the pixel box's
STRIP_PAD = np.float32(0.04)
STRIP_BIG = np.float32(1e30)


@njit(inline="always")
def _strip_params(A2, B2, C2, lo):
    """The ellipse where log2(alpha) >= log2(1/255), slightly enlarged as the pixel box,
    from a row's exponent coefficients: with dx = mx - px, dy = my - py, its dy range over
    the column dx is s dx -+ sqrt(P - Q dx^2), highest at dx = ut and lowest at -ut.
    Returns (s, P, Q, ut); a degenerate or indefinite conic gets P huge, Q = 0 (every row
    of the box).  Branch-free (the loop over Gaussians vectorises)."""
    a = -A2
    b = -B2
    c = -C2
    L = (lo - LOG2_ALPHA_THR) * STRIP_SCALE + STRIP_PAD
    det4 = np.float32(4.0) * a * c - b * b
    ok = (a > ZERO) & (c > ZERO) & (det4 > ZERO) & (L > ZERO)
    ic = ONE / c
    s = -HALF * b * ic
    P = L * ic
    Q = det4 * np.float32(0.25) * ic * ic
    ut = -HALF * b * np.sqrt(np.float32(4.0) * a * L / det4) / a  # the top point's dx
    return (s if ok else ZERO), (P if ok else STRIP_BIG), (Q if ok else ZERO), (ut if ok else ZERO)


@njit(inline="always")
def _strip_rows(s, P, Q, ut, mx, my, c0, c1, r0, r1, x):
    """Rows (lo, hi) within the box rows [r0, r1] where the ellipse of _strip_params meets
    the box columns [c0, c1] inside the strip of columns [x, x + 7] (hi < lo: none), all
    float32 holding integers (vectorises): every pixel of the strip with alpha >= 1/255
    lies in them.  Over the strip the ellipse's top is at the top point's dx clamped into
    the strip (its upper boundary is concave in dx), its bottom likewise."""
    ca = max(c0, x)
    cb = min(c1, x + np.float32(7.0))
    ua = mx - cb
    ub = mx - ca
    uc = min(max(ut, ua), ub)
    ud = min(max(-ut, ua), ub)
    wmax = s * uc + np.sqrt(max(ZERO, P - Q * uc * uc))
    wmin = s * ud - np.sqrt(max(ZERO, P - Q * ud * ud))
    lo = np.ceil(min(max(my - wmax, _F_LO), _F_HI))
    hi = np.floor(min(max(my - wmin, _F_LO), _F_HI))
    return max(r0, lo), (min(r1, hi) if ca <= cb else -ONE)


@njit(inline="always")
def _row_ellipse(rows, i):
    """(s, P, Q, ut, mx, my): row i's ellipse for _strip_rows."""
    sc, P, Q, ut = _strip_params(rows[i, P_A2], rows[i, P_B2], rows[i, P_C2], rows[i, P_LO])
    return sc, P, Q, ut, rows[i, P_MX], rows[i, P_MY]


@njit(inline="always")
def _column_strips(ell, c0, c1, r0, r1, xs):
    """Rows (lo0, hi0, lo1, hi1) of the ellipse ell (_row_ellipse), box [c0, c1] x [r0, r1],
    in the two 8-column strips of the tile column starting at column xs (all float32)."""
    sc, P, Q, ut, mx, my = ell
    lo0, hi0 = _strip_rows(sc, P, Q, ut, mx, my, c0, c1, r0, r1, xs)
    lo1, hi1 = _strip_rows(sc, P, Q, ut, mx, my, c0, c1, r0, r1, xs + np.float32(8.0))
    return lo0, hi0, lo1, hi1


SPAN_NONE = np.uint16(0x0F0F)  # an intersection's half-row spans when both halves are empty


@njit(inline="always")
def _unpack_half(sp, hh):
    """First and last tile row of half hh from an intersection's spans (first > last: none)."""
    v = np.int64(sp) >> (8 * hh)
    return v & 15, (v >> 4) & 15


@njit(inline="always")
def _pixel_box(rows, i, fW1, fH1):
    """Pixel columns [c0, c1] and rows [r0, r1] of row i's ellipse box clamped to the image
    (fW1, fH1 = W - 1, H - 1), as float32 (int32 -> float32 converts in vectors, int64 does
    not in AVX2)."""
    c0, c1 = _unpack_span(rows[i, P_BX])
    r0, r1 = _unpack_span(rows[i, P_BY])
    return (max(np.float32(c0), ZERO), min(np.float32(c1), fW1), max(np.float32(r0), ZERO),
            min(np.float32(r1), fH1))


NREC = 8  # a Gaussian's binning record: tile box x0 x1 y0 y1, the spans of its first 2x2 tiles


@njit(inline="always")
def _is_wide(rec, j):
    """Record j's tile box is larger than the 2x2 tiles whose spans the record holds."""
    return (np.int64(rec[j, 1]) - rec[j, 0] > 2) | (np.int64(rec[j, 3]) - rec[j, 2] > 2)


@njit(inline="always")
def _near_span(rec, j, tx, ty):
    """The spans record j holds for tile (tx, ty) of its first 2x2 tiles."""
    return rec[j, 4 + 2 * (tx - np.int64(rec[j, 0])) + (ty - np.int64(rec[j, 2]))]


@njit(inline="always")
def _pl(c):
    """Offset of plane c in a block's scratch of BV lanes per plane."""
    return np.uint64(c * BV)


@njit(inline="always")
def _half_span(lo, hi, t0):
    """Rows [lo, hi] clamped to the tile rows from t0 as a byte value, first row + 16 last
    row (tile-relative), 15 (first 15 > last 0) when none; float32 arithmetic (vectorises)."""
    a = max(lo, t0) - t0
    b = min(hi, t0 + np.float32(TS - 1)) - t0
    return (a + np.float32(16.0) * b) if a <= b else np.float32(15.0)


@njit(inline="always")
def _tile_spans(lo0, hi0, lo1, hi1, t0):
    """An intersection's spans (as a float32 integer) in the tile rows from t0, given the
    rows of the ellipse in the tile column's two strips."""
    return _half_span(lo0, hi0, t0) + np.float32(256.0) * _half_span(lo1, hi1, t0)


@njit(parallel=True, **_OPTS)
def bin_gaussians(vis, order, rows, radii, colors, colors_per_visible, W, H, ntx, nty, nchunks):
    """Scatter the visible Gaussians into per-tile lists, stable in depth order, in parallel.

    vis [n] indices of the visible Gaussians, order [n] their depth argsort (positions in
    vis), rows [N,PK] and radii [N,2] their projection.  colors [n,3] in vis order when colors_per_visible:
    written into the colour columns of rows [N,PK] (else the rows hold them already).  The
    compositing reads the rows where the projection wrote them: no copy into depth order.

    A Gaussian enters a tile of its tile box (gsplat's, from the radii, less the tiles its
    pixel box misses) only when its ellipse where alpha >= 1/255 meets the tile; in each
    8-column half of the tile the intersection records the rows the ellipse meets there
    (_strip_rows), so the compositing visits no tile and no half row where every pixel
    would fail the 1/255 test.

    Returns tile_start [ntiles+1] (int64), isect_ids [M] (int32 Gaussian indices, in depth
    order inside each tile), isect_slots [M] (int32, their positions in vis: where the
    backward accumulates), isect_spans [M] (uint16: per half, first | last tile row << 4,
    half 1 in the high byte; _unpack_half) and perm [n] (depth rank -> Gaussian index)."""
    n = order.shape[0]
    ntiles = ntx * nty
    perm = np.empty(n, np.int64)
    if colors_per_visible:
        for k in prange(n):  # ascending indices: the rows are written in memory order
            i = vis[k]
            rows[i, P_R] = colors[k, 0]
            rows[i, P_G] = colors[k, 1]
            rows[i, P_BL] = colors[k, 2]
    for j in prange(n):
        perm[j] = vis[order[j]]
    # each Gaussian's record, in visible order: rows read in memory order in blocks of BV; its
    # tile box and the spans of its first 2x2 tiles computed branch-free over a block (LLVM
    # leaves the loop scalar, the rows' bounds through vis unknown to it; copying them into a
    # scratch first makes it 8 lanes wide but the binning no faster, session 17).  Each worker
    # writes its own blocks: a scatter to depth ranks had both cores write the same cache lines
    # (as had the ranks' scatter: 0.25 ms of a 2.3 ms binning, 83 us in one thread)
    recv = np.empty((n, NREC), np.uint16)
    fW1, fH1 = np.float32(W - 1), np.float32(H - 1)
    inv = np.float32(1.0 / TS)
    for blk in prange((n + BV - 1) // BV):
        # the block's records as float planes of one flat scratch, unsigned offsets: LLVM sees
        # the planes are disjoint (no runtime alias checks that keep the loop scalar)
        sb = np.empty(NREC * BV, np.float32)
        k0 = blk * BV
        nb = min(BV, n - k0)
        for j in range(nb):
            u = np.uint64(j)
            i = vis[k0 + j]
            c0, c1, r0, r1 = _pixel_box(rows, i, fW1, fH1)
            x0, x1, y0, y1 = _tile_rect(rows[i, P_MX], rows[i, P_MY], radii[i, 0], radii[i, 1], ntx, nty)
            x0 = max(x0, np.floor(c0 * inv))  # less the tiles the pixel box misses
            x1 = min(x1, np.floor(c1 * inv) + ONE)
            y0 = max(y0, np.floor(r0 * inv))
            y1 = min(y1, np.floor(r1 * inv) + ONE)
            empty = (c1 < c0) | (r1 < r0) | (x1 <= x0) | (y1 <= y0)
            sb[_pl(0) + u] = x0
            sb[_pl(1) + u] = x0 if empty else x1
            sb[_pl(2) + u] = y0
            sb[_pl(3) + u] = y1
            ell = _row_ellipse(rows, i)
            for cx in range(2):
                lo0, hi0, lo1, hi1 = _column_strips(ell, c0, c1, r0, r1, (x0 + np.float32(cx)) * np.float32(TS))
                for ry in range(2):
                    sb[_pl(4 + 2 * cx + ry) + u] = _tile_spans(lo0, hi0, lo1, hi1,
                                                                      (y0 + np.float32(ry)) * np.float32(TS))
        for j in range(nb):
            for c in range(NREC):
                recv[k0 + j, c] = np.uint16(sb[_pl(c) + np.uint64(j)])
    # Gaussians with more than 2x2 tiles (few, but a third of the candidates at 300k full
    # resolution): their spans found once, by the counting pass, in a scratch per chunk
    # (and the records gathered into depth order, read in order by the passes below)
    fbase = np.zeros(nchunks + 1, np.int64)
    rec = np.empty((n, NREC), np.uint16)
    for c in prange(nchunks):
        m = 0
        for j in range(c * n // nchunks, (c + 1) * n // nchunks):
            k = order[j]
            for e in range(NREC):
                rec[j, e] = recv[k, e]
            if _is_wide(rec, j):
                m += (np.int64(rec[j, 1]) - rec[j, 0]) * (np.int64(rec[j, 3]) - rec[j, 2])
        fbase[c + 1] = m
    for c in range(nchunks):
        fbase[c + 1] += fbase[c]
    far = np.empty(fbase[nchunks], np.uint16)
    cnt = np.zeros((nchunks, ntiles), np.int64)
    for c in prange(nchunks):
        q = fbase[c]
        for j in range(c * n // nchunks, (c + 1) * n // nchunks):
            x0, x1, y0, y1 = np.int64(rec[j, 0]), np.int64(rec[j, 1]), np.int64(rec[j, 2]), np.int64(rec[j, 3])
            if _is_wide(rec, j):
                q = _far_spans(rows, perm[j], x0, x1, y0, y1, W, H, far, q)
                q0 = q - (x1 - x0) * (y1 - y0)
                for tx in range(x0, x1):
                    for ty in range(y0, y1):
                        cnt[c, ty * ntx + tx] += np.int64(far[q0] != SPAN_NONE)
                        q0 += 1
                continue
            for tx in range(x0, x1):
                for ty in range(y0, y1):
                    cnt[c, ty * ntx + tx] += np.int64(_near_span(rec, j, tx, ty) != SPAN_NONE)  # branch-free
    tile_start = np.empty(ntiles + 1, np.int64)
    acc = 0
    for t in range(ntiles):
        tile_start[t] = acc
        for c in range(nchunks):
            v = cnt[c, t]
            cnt[c, t] = acc
            acc += v
    tile_start[ntiles] = acc
    ids = np.empty(acc, np.int32)
    slots = np.empty(acc, np.int32)
    spans = np.empty(acc, np.uint16)
    for c in prange(nchunks):
        q = fbase[c]
        for j in range(c * n // nchunks, (c + 1) * n // nchunks):
            i = perm[j]
            kk = order[j]
            x0, x1, y0, y1 = np.int64(rec[j, 0]), np.int64(rec[j, 1]), np.int64(rec[j, 2]), np.int64(rec[j, 3])
            wide = _is_wide(rec, j)
            for tx in range(x0, x1):
                for ty in range(y0, y1):
                    if wide:
                        sp = far[q]
                        q += 1
                    else:
                        sp = _near_span(rec, j, tx, ty)
                    if sp != SPAN_NONE:
                        t = ty * ntx + tx
                        p = cnt[c, t]
                        ids[p] = i
                        slots[p] = kk
                        spans[p] = sp
                        cnt[c, t] = p + 1
    return tile_start, ids, slots, spans, perm


@njit(**_NO_NRT, **_OPTS)
def _far_spans(rows, i, x0, x1, y0, y1, W, H, out, q):
    """The spans of Gaussian i in each tile of its tile box [x0,x1) x [y0,y1) (column-major)
    into out[q:], from its row; returns the next q.  Not inlined: the binning loops rarely
    need it and stay lean."""
    c0, c1, r0, r1 = _pixel_box(rows, i, np.float32(W - 1), np.float32(H - 1))
    ell = _row_ellipse(rows, i)
    for tx in range(x0, x1):
        lo0, hi0, lo1, hi1 = _column_strips(ell, c0, c1, r0, r1, np.float32(TS * tx))
        for ty in range(y0, y1):
            out[q] = np.uint16(_tile_spans(lo0, hi0, lo1, hi1, np.float32(TS * ty)))
            q += 1
    return q


# --------------------------------------------------------------------------- compositing


@njit(**_OPTS)
def make_schedule(tile_cost, nworkers):
    """Static balanced schedule: tiles sorted by estimated cost (stable), dealt to the
    workers in snake order (0,1,..,n-1,n-1,..,0,...).  Returns (sched [ntiles], wstart
    [nw+1]): worker w runs tiles sched[wstart[w]:wstart[w+1]], costliest first."""
    nt = tile_cost.shape[0]
    order = np.argsort(-tile_cost, kind="mergesort")
    worker = np.empty(nt, np.int64)
    wstart = np.zeros(nworkers + 1, np.int64)
    for p in range(nt):
        r = p % nworkers
        w = r if (p // nworkers) % 2 == 0 else nworkers - 1 - r
        worker[p] = w
        wstart[w + 1] += 1
    for w in range(nworkers):
        wstart[w + 1] += wstart[w]
    fill = wstart[:-1].copy()
    sched = np.empty(nt, np.int64)
    for p in range(nt):
        w = worker[p]
        sched[fill[w]] = order[p]
        fill[w] += 1
    return sched, wstart


KEYS_MIN_PER_CHUNK = 16384


@njit(parallel=True, **_OPTS)
def visible_depth_keys(radii, rows, nchunks=1):
    """Indices of the visible Gaussians (radii [N,2] > 0), ascending, and their depths'
    float32 bits as uint32 sort keys (depth >= near > 0, so the bits sort like the values);
    counted, then written, in parallel over up to nchunks contiguous chunks."""
    N = radii.shape[0]
    nc = max(1, min(nchunks, N // KEYS_MIN_PER_CHUNK))
    start = np.zeros(nc + 1, np.int64)
    for c in prange(nc):
        m = 0
        for i in range(c * N // nc, (c + 1) * N // nc):
            m += 1 if radii[i, 0] > 0 else 0
        start[c + 1] = m
    for c in range(nc):
        start[c + 1] += start[c]
    n = start[nc]
    vis = np.empty(n, np.int64)
    z = np.empty(n, np.float32)
    for c in prange(nc):
        j = start[c]
        for i in range(c * N // nc, (c + 1) * N // nc):
            if radii[i, 0] > 0:
                vis[j] = i
                z[j] = rows[i, P_Z]
                j += 1
    return vis, z.view(np.uint32)


@njit(inline="always")
def _empty_lines(n, dtype):
    """np.empty(n, dtype) starting on a 64-byte cache line (numba aligns to 32 bytes): the
    compositing workers' scratch planes, whose 16-lane loads and stores at even half rows
    then straddle no line (and whose speed no longer depends on where the allocation fell:
    about 1.05x on the forward, 1.03x on the backward in one A/B).  A view: once per worker,
    not per block (per block of the projection the views cost more than the split lines)."""
    raw = np.empty(n + CACHE_LINE, dtype)  # (CACHE_LINE elements: at least a line's bytes)
    off = (-raw.ctypes.data % CACHE_LINE) // raw.itemsize
    return raw[off:off + n]


ST_PAD = 16  # floats after the compositing's scratch planes (a Vec16 step's second half row at the last row)


@njit(inline="always")
def _padded_scratch(nplanes):
    """A compositing worker's scratch: nplanes planes of a tile's 256 floats on cache lines,
    then ST_PAD zeros, so that a 16-lane step at the last plane's last half row reads finite
    (masked) lanes past it."""
    st = _empty_lines(nplanes * TS * TS + ST_PAD, np.float32)
    for q in range(ST_PAD):
        st[nplanes * TS * TS + q] = ZERO
    return st


@njit(parallel=True, **_OPTS)
def raster_fwd(tlist, wstart, tile_start, ids, spans, rows, W, H, ntx, bg, out_rgb, out_depth, out_alpha, aux,
               out_flags, tile_evals):
    """Front-to-back compositing of rgb + z per 16x16 tile, tiles dealt to the workers by
    the schedule (tlist, wstart).

    Writes the outputs out_rgb [H,W,3] (with (1 - alpha) bg [3] added), out_depth [H,W]
    (expected z, 0 where alpha = 0), out_alpha [H,W], and what the backward reads:
    aux [ntiles, NAUX * 256] float32, per tile the planes A_T (final transmittance),
    A_Z (sum(w z)) and A_L (the last composited Gaussian at the pixel, tile-relative,
    -1 if none) in the scratch's half-major pixel order ([0,0]: a forward-only render,
    nothing written), and out_flags [n_isect] uint8: bit h set when the intersection
    composited some pixel in the tile's 8-column half h (the backward skips the others:
    their gradient is 0)."""
    nw = wstart.shape[0] - 1
    npx = H * W
    # flat views of the images: the tiles store half rows at unsigned offsets (vector stores)
    outs = (out_rgb.reshape(3 * npx), out_depth.reshape(npx), out_alpha.reshape(npx))
    aflat = aux.reshape(aux.size)
    for w in prange(nw):
        st = _padded_scratch(NPF)
        alive = np.empty(2 * TS, np.int64)
        for j in range(wstart[w], wstart[w + 1]):
            t = tlist[j]
            tile_evals[t] = _tile_fwd(t, tile_start, ids, spans, rows, W, H, ntx, bg, outs, aflat, out_flags, st,
                                      alive)


# What the forward keeps of a tile for the backward: three of its scratch planes, copied
# whole (a tile's 3 KiB, on whole cache lines) and read back in the same order, no [H,W]
# images for them and none at all for a forward-only render.  (Their stores are about a
# fifteenth of the forward either way: what costs is the bytes, not the layout.)
NAUX = 3
A_T, A_Z, A_L = [np.uint64(256 * i) for i in range(NAUX)]


# Scratch of one tile: flat float32 planes of 256 lanes.  Inside a plane the pixels are
# "half-major": the left 8 columns of all 16 rows first, then the right 8 (pixel (r, l)
# at 128 (l >> 3) + 8 r + (l & 7)), so the part of a Gaussian's box inside one half is
# one contiguous run, composited by one branch-free SIMD loop with a single reduction at
# its end (no per-row loop overhead).  A single flat array indexed with unsigned offsets
# lets LLVM see that the planes are disjoint (no runtime alias checks, no negative-index
# wraparound); no array views are made in the hot loops (views cost atomic reference
# counting).
NPF = 8  # forward planes: T, last, acc r g b z, pixel x, pixel y
F_T, F_L, F_R, F_G, F_B, F_Z, F_PX, F_PY = [np.uint64(256 * i) for i in range(8)]


@njit(fastmath={"contract", "reassoc", "nsz"}, **_NO_NRT, **_OPTS)
def _tile_fwd(t, tile_start, ids, spans, rows, W, H, ntx, bg, outs, aux, out_flags, st, alive):
    """One tile.  T < 0 marks a finished pixel (|T| is its final transmittance); pixels
    outside the image start finished.  ``last`` holds the index of the last composited
    Gaussian relative to the tile start (exact in float32).  Each Gaussian is applied to
    the half rows its intersection's spans give (those its ellipse meets), less the half
    rows at either end where every pixel has finished (``alive`` [32] counts the
    compositing pixels of each half row); the per-pixel tests are the exact ones."""
    wide_vectors()  # the pixel loop 16 lanes wide where the CPU has them (_vector_width)
    ty = t // ntx
    tx = t - ty * ntx
    x0 = tx * TS
    y0 = ty * TS
    x1 = min(x0 + TS, W)
    y1 = min(y0 + TS, H)
    k0 = tile_start[t]
    nalive = 0  # pixels still compositing
    for hh in range(2):  # in plane order, 8 pixels at a time (vectorised)
        xh = x0 + 8 * hh
        for r in range(TS):
            base = np.uint64(128 * hh + 8 * r)
            rin = y0 + r < y1
            c = 0
            for l in range(8):
                p = base + np.uint64(l)
                inside = rin & (xh + l < x1)
                c += 1 if inside else 0
                st[F_T + p] = ONE if inside else -ONE
                st[F_L + p] = -ONE
                st[F_R + p] = ZERO
                st[F_G + p] = ZERO
                st[F_B + p] = ZERO
                st[F_Z + p] = ZERO
                st[F_PX + p] = np.float32(xh + l)
                st[F_PY + p] = np.float32(y0 + r)
            alive[16 * hh + r] = c
            nalive += c
    nev = 0
    k1 = tile_start[t + 1]
    z16, one16, thr16, amax16 = vsplat16(ZERO), vsplat16(ONE), vsplat16(LOG2_ALPHA_THR), vsplat16(ALPHA_MAX)
    tmin16 = vsplat16(T_MIN)
    lrow = vlane_rows16()
    for k in range(k0, k1):
        if nalive <= 0:
            break
        out_flags[k] = 0
        if k + PREFETCH < k1:
            _prefetch_row(rows, ids[k + PREFETCH])
        gi = ids[k]
        mx = rows[gi, P_MX]
        my = rows[gi, P_MY]
        A2 = rows[gi, P_A2]
        B2 = rows[gi, P_B2]
        C2 = rows[gi, P_C2]
        lo = rows[gi, P_LO]
        cz = rows[gi, P_Z]
        cr = rows[gi, P_R]
        cg = rows[gi, P_G]
        cb = rows[gi, P_BL]
        kf = np.float32(k - k0)
        mxv, myv = vsplat16(mx), vsplat16(my)
        A2v, B2v, C2v, lov = vsplat16(A2), vsplat16(B2), vsplat16(C2), vsplat16(lo)
        crv, cgv, cbv, czv = vsplat16(cr), vsplat16(cg), vsplat16(cb), vsplat16(cz)
        kfv = vsplat16(kf)
        sp = spans[k]
        flags = 0
        for hh in range(2):
            ra0, ra1 = _unpack_half(sp, hh)  # the rows where the ellipse meets the half, less the finished ones
            while ra0 <= ra1 and alive[16 * hh + ra0] == 0:
                ra0 += 1
            while ra1 >= ra0 and alive[16 * hh + ra1] == 0:
                ra1 -= 1
            if ra1 < ra0:
                continue
            nev += 8 * (ra1 - ra0 + 1)
            # 16 pixels (two half rows) a step; the second half row of the last step may lie
            # past the run (masked: its state is stored back unchanged).  One loop with a
            # fixed step, no vector loop and remainder loop for the loop vectoriser to choose
            # between at each run
            ra1v = vsplat16(ra1)
            stopm = compm = z16 < z16  # the lanes where a pixel stopped / composited in the run
            for r in range(ra0, ra1 + 1, 2):
                p = np.uint64(128 * hh + 8 * r)
                dx = mxv - vload16(st, F_PX + p)
                dy = myv - vload16(st, F_PY + p)
                tn = A2v * dx * dx + C2v * dy * dy + B2v * dx * dy  # -log2(e) power
                tl = tn + lov  # log2(alpha) before the clamp at 0.99
                # the selects below drop every value computed for an invalid pixel, so the
                # exponential needs no clamping (tl >= log2(1/255) bounds it where it counts)
                a = vmin(amax16, vexp2_unclamped(tl))
                Tp = vload16(st, F_T + p)
                nT = Tp * (one16 - a)
                valid = (vsplat16(r) + lrow <= ra1v) & (tn <= z16) & (tl >= thr16) & (Tp > z16)
                comp = valid & (nT > tmin16)
                stop = valid & (nT <= tmin16)
                w = vselect(comp, a * Tp, z16)
                vstore(st, F_R + p, vload16(st, F_R + p) + w * crv)
                vstore(st, F_G + p, vload16(st, F_G + p) + w * cgv)
                vstore(st, F_B + p, vload16(st, F_B + p) + w * cbv)
                vstore(st, F_Z + p, vload16(st, F_Z + p) + w * czv)
                # composited: nT; stopped here: -Tp (finished); otherwise unchanged
                vstore(st, F_T + p, vselect(comp, nT, vselect(stop, z16 - Tp, Tp)))
                vstore(st, F_L + p, vselect(comp, kfv, vload16(st, F_L + p)))
                stopm = stopm | stop
                compm = compm | comp
            nst = vany(stopm)
            ncomp = vany(compm)
            if ncomp:
                flags |= 1 << hh
            if nst:  # some pixels finished: recount the run's half rows (rare)
                for r in range(ra0, ra1 + 1):
                    c = 0
                    for l in range(8):
                        c += 1 if st[F_T + np.uint64(128 * hh + 8 * r + l)] > ZERO else 0
                    nalive -= alive[16 * hh + r] - c
                    alive[16 * hh + r] = c
        out_flags[k] = flags
    for hh in range(2):  # outputs in plane order, a half row of 8 pixels at a time
        xh = x0 + 8 * hh
        nx = min(8, x1 - xh)
        for r in range(y1 - y0):
            base = np.uint64(128 * hh + 8 * r)
            o = np.uint64((y0 + r) * W + xh)  # the half row's first pixel in the flat images
            if nx == 8:
                _write_half_row(st, base, o, bg, outs)
            else:  # the image's right edge
                for l in range(nx):
                    _write_pixel(st, base + np.uint64(l), o + np.uint64(l), bg, outs)
    if aux.size:  # with gradients: the planes the backward starts from (vectorised)
        ab = np.uint64(t * NAUX * TS * TS)
        for p in range(TS * TS):
            u = np.uint64(p)
            aux[ab + A_T + u] = abs(st[F_T + u])
            aux[ab + A_Z + u] = st[F_Z + u]
            aux[ab + A_L + u] = st[F_L + u]
    return nev


@njit(inline="always")
def _write_half_row(st, p, o, bg, outs):
    """The forward's outputs of the 8 pixels at plane offset p, flat image offset o, in
    vectors (the scalar stores at numba's signed indices cost a fifth of the kernel)."""
    out_rgb, out_depth, out_alpha = outs
    one, zero = vsplat(ONE), vsplat(ZERO)
    Tf = vabs(vload(st, F_T + p))
    a = one - Tf
    accz = vload(st, F_Z + p)
    vstore3(out_rgb, np.uint64(3) * o, vload(st, F_R + p) + Tf * vsplat(bg[0]), vload(st, F_G + p) + Tf * vsplat(bg[1]),
            vload(st, F_B + p) + Tf * vsplat(bg[2]))
    pos = a > zero
    vstore(out_depth, o, vselect(pos, accz / vselect(pos, a, one), zero))
    vstore(out_alpha, o, a)


@njit(inline="always")
def _write_pixel(st, p, o, bg, outs):
    """The forward's outputs of the pixel at plane offset p, flat image offset o."""
    out_rgb, out_depth, out_alpha = outs
    Tf = abs(st[F_T + p])
    a = ONE - Tf
    accz = st[F_Z + p]
    o3 = np.uint64(3) * o
    out_rgb[o3] = st[F_R + p] + Tf * bg[0]
    out_rgb[o3 + np.uint64(1)] = st[F_G + p] + Tf * bg[1]
    out_rgb[o3 + np.uint64(2)] = st[F_B + p] + Tf * bg[2]
    out_depth[o] = accz / a if a > ZERO else ZERO
    out_alpha[o] = a


@njit(inline="always")
def _zero_raster_grads(g_xy, g_abs, g_geom, g_col, col_rows, a, b):
    for i in range(a, b):
        for c in range(2):
            g_xy[i, c] = 0.0
            if g_abs is not None:
                g_abs[i, c] = 0.0
        for c in range(5):
            g_geom[i, c] = 0.0
        if col_rows:
            for c in range(3):
                g_col[i, c] = 0.0


@njit(parallel=True, **_OPTS)
def raster_bwd(tlist, wstart, tile_start, ids, slots, spans, rows, W, H, ntx, bg, aux, out_flags, v_rgb, v_depth,
               v_alpha, vis, colors_per_visible, g_xy, g_abs, g_geom, g_col):
    """Back-to-front gradient pass from dL/d(rgb [H,W,3], depth [H,W], alpha [H,W]);
    v_alpha [0,0] when the loss did not use alpha (nothing to zero and read per pixel);
    aux the forward's per-tile planes (raster_fwd).

    For each visible Gaussian i = vis[k] it writes row i of g_xy [N,2] = dL/dmeans2d,
    g_abs [N,2] = the sums of |dL/dmeans2d| over pixels (gsplat's absgrad; None skips
    them, compiled out: about a twentieth of the kernel), g_geom [N,5] = dL/d(A, B, C,
    opacity, z), and g_col = dL/d rgb at row i of [N,3] (row k of [n,3] when
    colors_per_visible).  Rows of culled Gaussians are zeroed here (vis [n] ascending)."""
    nw = wstart.shape[0] - 1
    n = vis.shape[0]
    if g_abs is None:  # the |dL/dmeans2d| slots only for absgrad: 17 % less to zero and sum
        ng = NG - 2
    else:
        ng = NG
    buf = np.empty((nw, n, ng), np.float32)  # per-worker sums, row k for vis[k]
    bflat = buf.reshape(nw * n * ng)  # the same memory, for the tiles' vector updates
    npx = H * W
    # flat views of the images: the tiles read half rows at unsigned offsets (vector loads)
    ins = (aux.reshape(aux.size), v_rgb.reshape(3 * npx), v_depth.reshape(npx), v_alpha.reshape(v_alpha.size))
    for w in prange(nw):
        buf[w] = 0.0  # each worker zeroes (and first-touches) its own partial sums
        st = _padded_scratch(NPB)  # (the masked lanes' 0 times them must stay 0)
        rowlast = np.empty(2 * TS, np.float32)
        for j in range(wstart[w], wstart[w + 1]):
            _tile_bwd(tlist[j], tile_start, ids, slots, spans, rows, W, H, ntx, bg, ins, out_flags, g_abs, st, buf,
                      bflat, w, rowlast)
    N = g_xy.shape[0]
    for k in prange(n):  # buf rows and output rows both in memory order
        ga, gb = _gap(vis, k, N)
        _zero_raster_grads(g_xy, g_abs, g_geom, g_col, not colors_per_visible, ga, gb)
        if k == n - 1:
            ga, gb = _gap(vis, n, N)
            _zero_raster_grads(g_xy, g_abs, g_geom, g_col, not colors_per_visible, ga, gb)
        for c in range(1, nw):  # sum the workers' partial sums into buf[0]
            for m in range(ng):
                buf[0, k, m] += buf[c, k, m]
        i = vis[k]
        for m in range(5):
            g_geom[i, m] = buf[0, k, 2 + m]
        g_xy[i, 0] = buf[0, k, 0]
        g_xy[i, 1] = buf[0, k, 1]
        if g_abs is not None:
            g_abs[i, 0] = buf[0, k, 10]
            g_abs[i, 1] = buf[0, k, 11]
        ci = np.int64(k) if colors_per_visible else np.int64(i)
        g_col[ci, 0] = buf[0, k, 7]
        g_col[ci, 1] = buf[0, k, 8]
        g_col[ci, 2] = buf[0, k, 9]


@njit(**_OPTS)
def background_grad(aux, v_rgb, ntx):
    """dL/d background [3] (float64) of rgb = acc + T bg: the sum over pixels of
    v_rgb [H,W,3] times the final transmittance, from the forward's per-tile planes."""
    H, W = v_rgb.shape[0], v_rgb.shape[1]
    g = np.zeros(3)
    for y in range(H):
        for x in range(W):
            t = (y // TS) * ntx + x // TS
            r, l = y % TS, x % TS
            T = aux[t, A_T + np.uint64(128 * (l >> 3) + 8 * r + (l & 7))]
            for c in range(3):
                g[c] += np.float64(v_rgb[y, x, c]) * T
    return g


NPB = 9  # backward planes: T (running), last, SF, dL/dfeat r g b z, pixel x, y.  SF = S . dL/dfeat
#   - T_final dL/dalpha, S the colour and depth composited behind the current Gaussian: dL/dfeat is fixed
#   per pixel, so the dot product is accumulated instead of S's four channels
(B_T, B_L, B_SF, B_F0, B_F1, B_F2, B_F3, B_PX, B_PY) = [np.uint64(256 * i) for i in range(NPB)]


@njit(inline="always")
def _read_half_row(st, p, o, ab, bg, ins):
    """The backward's pixel state of the 8 pixels at plane offset p, flat image offset o
    (all inside the image), tile ab of the forward's planes, in vectors; returns their last
    composited Gaussian, relative to the tile's first (-1: none)."""
    aux, v_rgb, v_depth, v_alpha = ins
    one, zero = vsplat(ONE), vsplat(ZERO)
    Tf = vload(aux, ab + A_T + p)
    rel = vload(aux, ab + A_L + p)
    vr, vg, vb = vload3(v_rgb, np.uint64(3) * o)
    a = one - Tf
    # rgb = acc + T bg, depth = accz / alpha, alpha = 1 - T: gradients w.r.t. the accumulated
    # channels and alpha
    va = zero - (vr * vsplat(bg[0]) + vg * vsplat(bg[1]) + vb * vsplat(bg[2]))
    if v_alpha.size:  # empty: the loss did not use alpha
        va = va + vload(v_alpha, o)
    pos = a > zero
    ap = vselect(pos, a, one)
    vz = vselect(pos, vload(v_depth, o) / ap, zero)
    va = va - vz * (vload(aux, ab + A_Z + p) / ap)
    vstore(st, B_T + p, Tf)
    vstore(st, B_L + p, rel)
    vstore(st, B_F0 + p, vr)
    vstore(st, B_F1 + p, vg)
    vstore(st, B_F2 + p, vb)
    vstore(st, B_F3 + p, vz)
    vstore(st, B_SF + p, zero - Tf * va)  # d alpha / d a_i = T_final / (1 - a_i); S = 0
    return vmaxlane(rel)


@njit(inline="always")
def _read_pixel(st, p, o, ab, inside, bg, ins):
    """_read_half_row for one pixel (one outside the image composites nothing)."""
    aux, v_rgb, v_depth, v_alpha = ins
    if not inside:
        st[B_T + p] = ONE
        st[B_L + p] = -ONE
        st[B_F0 + p] = ZERO
        st[B_F1 + p] = ZERO
        st[B_F2 + p] = ZERO
        st[B_F3 + p] = ZERO
        st[B_SF + p] = ZERO
        return -ONE
    Tf = aux[ab + A_T + p]
    rel = aux[ab + A_L + p]
    o3 = np.uint64(3) * o
    vr = v_rgb[o3]
    vg = v_rgb[o3 + np.uint64(1)]
    vb = v_rgb[o3 + np.uint64(2)]
    a = ONE - Tf
    va = ZERO - (vr * bg[0] + vg * bg[1] + vb * bg[2])
    if v_alpha.size:  # empty: the loss did not use alpha
        va += v_alpha[o]
    vz = ZERO
    if a > ZERO:
        vz = v_depth[o] / a
        va -= vz * (aux[ab + A_Z + p] / a)
    st[B_T + p] = Tf
    st[B_L + p] = rel
    st[B_F0 + p] = vr
    st[B_F1 + p] = vg
    st[B_F2 + p] = vb
    st[B_F3 + p] = vz
    st[B_SF + p] = -(Tf * va)
    return rel


@njit(fastmath={"reassoc", "nsz", "contract"}, **_NO_NRT, **_OPTS)
def _tile_bwd(t, tile_start, ids, slots, spans, rows, W, H, ntx, bg, ins, out_flags, g_abs, st, buf, bflat, w,
              rowlast):
    """One tile, back to front (half-major scratch planes, see above): the transmittance
    in front of each Gaussian is recovered by division, S accumulates the colour behind
    it.  The pixel loop is written in sixteen-lane vectors (``Vec16``: two consecutive half
    rows a step, the second masked off when the run ends at the first; 1.12x against one
    half row a step): the per-Gaussian sums over pixels stay vectors over both halves' runs
    and are reduced once per intersection (reassociated), eight of them by one transposing
    add tree into their eight contiguous slots of the worker's buffer (``bflat`` is ``buf``
    flat)."""
    wide_vectors()  # Vec16 in 512-bit registers where the CPU has them (_vector_width)
    ty = t // ntx
    tx = t - ty * ntx
    x0 = tx * TS
    y0 = ty * TS
    x1 = min(x0 + TS, W)
    y1 = min(y0 + TS, H)
    k0 = tile_start[t]
    ab = np.uint64(t * NAUX * TS * TS)  # the tile's planes from the forward
    # each half row's pixel state from the forward's planes and the incoming gradients, and
    # the last Gaussian composited in it (tile-relative, -1: none)
    lanes = vlanes()
    for hh in range(2):
        xh = x0 + 8 * hh
        nx = min(8, x1 - xh)
        for r in range(TS):
            p = np.uint64(128 * hh + 8 * r)
            vstore(st, B_PX + p, vsplat(xh) + lanes)
            vstore(st, B_PY + p, vsplat(y0 + r))
            if nx == 8 and y0 + r < y1:
                rowlast[16 * hh + r] = _read_half_row(st, p, np.uint64((y0 + r) * W + xh), ab, bg, ins)
            else:  # the image's edges
                m = -ONE
                for l in range(8):
                    inside = (l < nx) and (y0 + r < y1)
                    o = np.uint64((y0 + r) * W + xh + l) if inside else np.uint64(0)
                    m = max(m, _read_pixel(st, p + np.uint64(l), o, ab, inside, bg, ins))
                rowlast[16 * hh + r] = m
    mrel = -ONE
    for q in range(2 * TS):
        mrel = max(mrel, rowlast[q])
    lrow = vlane_rows16()
    if mrel < ZERO:
        return
    kmax = k0 + np.int64(mrel)
    for k in range(kmax, k0 - 1, -1):
        flags = out_flags[k]
        if k - PREFETCH >= k0:
            _prefetch_row(rows, ids[k - PREFETCH])
            _prefetch_row3_w(buf, w, slots[k - PREFETCH])
        if flags == 0:  # composited nothing in this tile: zero gradient, no state change
            continue
        gi = ids[k]
        g = slots[k]
        mx = rows[gi, P_MX]
        my = rows[gi, P_MY]
        A = rows[gi, P_A]
        B = rows[gi, P_B]
        C = rows[gi, P_C]
        o = rows[gi, P_O]
        cz = rows[gi, P_Z]
        cr = rows[gi, P_R]
        cg = rows[gi, P_G]
        cb = rows[gi, P_BL]
        kf = np.float32(k - k0)
        A2 = rows[gi, P_A2]
        B2 = rows[gi, P_B2]
        C2 = rows[gi, P_C2]
        lo = rows[gi, P_LO]
        # the running sums stay vectors over both halves' runs (Vec16: two half rows a step),
        # reduced once below
        z16 = vsplat16(ZERO)
        sx = sy = gA = gB = gC = go = gr = gg = gb = gz = amx = amy = z16
        mxv, myv = vsplat16(mx), vsplat16(my)
        A2v, B2v, C2v, lov = vsplat16(A2), vsplat16(B2), vsplat16(C2), vsplat16(lo)
        kfv, one16, thr16, amax16 = vsplat16(kf), vsplat16(ONE), vsplat16(LOG2_ALPHA_THR), vsplat16(ALPHA_MAX)
        half16 = vsplat16(HALF)
        crv, cgv, cbv, czv = vsplat16(cr), vsplat16(cg), vsplat16(cb), vsplat16(cz)
        Av, Bv, Cv = vsplat16(A), vsplat16(B), vsplat16(C)
        sp = spans[k]
        hit = False
        for hh in range(2):
            if (flags >> hh) & 1 == 0:
                continue
            # the forward's rows, less the half rows where every pixel stopped before this Gaussian
            ra0, ra1 = _unpack_half(sp, hh)
            while ra0 <= ra1 and kf > rowlast[16 * hh + ra0]:
                ra0 += 1
            while ra1 >= ra0 and kf > rowlast[16 * hh + ra1]:
                ra1 -= 1
            if ra1 < ra0:
                continue
            hit = True
            # one pass over the run, 16 pixels (two half rows) a step: the pixel state steps back
            # and the sums take this Gaussian's share; the second half row of the last step may
            # lie past the run (masked: its state is stored back unchanged, its sums get 0)
            ra1v = vsplat16(ra1)
            for r in range(ra0, ra1 + 1, 2):
                p = np.uint64(128 * hh + 8 * r)
                dx = mxv - vload16(st, B_PX + p)
                dy = myv - vload16(st, B_PY + p)
                tn = A2v * dx * dx + C2v * dy * dy + B2v * dx * dy  # -log2(e) power
                tl = tn + lov
                araw = vexp2_clamped(tl)  # o exp(-power)
                a = vmin(amax16, araw)
                # the forward's tests, in the run's rows
                vf = (vsplat16(r) + lrow <= ra1v) & (kfv <= vload16(st, B_L + p)) & (tn <= z16) & (tl >= thr16)
                ra = one16 / (one16 - a)
                # the transmittance in front of this Gaussian where vf, elsewhere unchanged (times
                # 1), stored whole: LLVM makes a select of the loaded value a masked store, and no
                # load forwards from one (the next Gaussian's waited for it to reach the cache)
                Tp = vload16(st, B_T + p) * vselect(vf, ra, one16)
                vstore(st, B_T + p, Tp)
                wv = vselect(vf, a * Tp, z16)
                f0 = vload16(st, B_F0 + p)
                f1 = vload16(st, B_F1 + p)
                f2 = vload16(st, B_F2 + p)
                f3 = vload16(st, B_F3 + p)
                gr = gr + wv * f0
                gg = gg + wv * f1
                gb = gb + wv * f2
                gz = gz + wv * f3
                # dL/da = Tp (c . f) - SF / (1 - a)
                d_col = crv * f0 + cgv * f1 + cbv * f2 + czv * f3
                sf = vload16(st, B_SF + p)
                va = Tp * d_col - ra * sf
                vstore(st, B_SF + p, sf + wv * d_col)
                vam = vselect(vf & (araw <= amax16), va, z16)  # no gradient through the clamp
                vs = z16 - a * vam
                go = go + araw * vam  # o dL/do: divided by o below
                dxs = dx * vs
                dys = dy * vs
                gA = gA + half16 * dx * dxs
                gB = gB + dy * dxs
                gC = gC + half16 * dy * dys
                sx = sx + dxs  # dL/dmeans2d = conic . (sum dx vs, sum dy vs)
                sy = sy + dys
                if g_abs is not None:  # None: numba prunes the branch at compile time
                    amx = amx + vabs((Av * dx + Bv * dy) * vs)
                    amy = amy + vabs((Bv * dx + Cv * dy) * vs)
        if hit:
            sum_x = vsum(sx)
            sum_y = vsum(sy)
            buf[w, g, 0] += A * sum_x + B * sum_y
            buf[w, g, 1] += B * sum_x + C * sum_y
            # slots 2-9 (conic A B C, opacity, z, r g b) in one vector: their eight sums at once
            q = np.uint64((w * buf.shape[1] + g) * buf.shape[2] + 2)
            vstore(bflat, q, vload(bflat, q) + vsum8(vfold(gA), vfold(gB), vfold(gC), vfold(go) * vsplat(ONE / o),
                                                     vfold(gz), vfold(gr), vfold(gg), vfold(gb)))
            if g_abs is not None:
                buf[w, g, 10] += vsum(amx)
                buf[w, g, 11] += vsum(amy)
