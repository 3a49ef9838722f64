"""numba kernels of the CPU backend: projection (no-grad path), binning, compositing
forward and backward.  float32 throughout the hot loops.

Layout conventions
------------------
* Gaussians are "compact": only the visible ones, indexed 0..n-1.
* ``pack`` [n, PK] float32 rows hold everything the compositing reads about one
  Gaussian (one 64-byte cache line):  mx my A B C o q invA detc r g b z _ _ _
  where (A, B, C) is the conic (power = 0.5(A dx^2 + C dy^2) + B dx dy) and
  q = 2 ln(o / (1/255)) + margin bounds the Mahalanobis^2 where alpha >= 1/255.
* Tiles are 16x16 pixels, id = ty * ntx + tx; ``tile_start`` [ntiles+1] offsets into
  ``isect_ids`` (compact Gaussian ids, depth-sorted inside each tile).
* Pixel centres are at integer coordinates (K convention); gsplat's are at +0.5, so
  the tile-box arithmetic below adds 0.5 to reproduce gsplat's tile sets exactly.

Pixel spans: a Gaussian's alpha is >= 1/255 only inside the ellipse
A dx^2 + 2B dx dy + C dy^2 <= 2 ln(255 o), which lies inside its (opacity-aware, at most
3.33 sigma) box, hence inside its tiles.  So the kernels only visit, in each row, the
pixels of the ellipse's (slightly enlarged) span; every other pixel of the tile would
have been skipped by the 1/255 test anyway.  The per-pixel tests are the exact ones.
"""

from __future__ import annotations

import math

import llvmlite.ir as llir
import numba
import numpy as np
from numba import njit, prange, types
from numba.core.extending import intrinsic

F32 = np.float32
ALPHA_THR = np.float32(1.0 / 255.0)
ALPHA_MAX = np.float32(0.99)
T_MIN = np.float32(1e-4)
HALF = np.float32(0.5)
ONE = np.float32(1.0)
ZERO = np.float32(0.0)
TS = 16
PK = 16  # floats per packed Gaussian
NG = 12  # per-Gaussian gradient slots: mx my A B C o r g b z |mx| |my|

_OPTS = dict(cache=True, nogil=True, error_model="numpy")

LOG2E_NEG = np.float32(-1.4426950408889634)
LN2 = np.float32(0.6931471805599453)
T_LO = np.float32(-126.0)
F128 = np.float32(128.0)
F128_5 = np.float32(128.5)
F127 = np.float32(127.0)
F2_23 = np.float32(8388608.0)
_P = [np.float32(1.0 / math.factorial(k)) for k in range(8)]
P2, P3, P4, P5, P6, P7 = _P[2], _P[3], _P[4], _P[5], _P[6], _P[7]


@intrinsic
def _bits_to_f32(typingctx, x):
    """Reinterpret the bits of an int32 as a float32."""
    if isinstance(x, types.Integer) and x.bitwidth == 32:
        def codegen(context, builder, signature, args):
            return builder.bitcast(args[0], llir.FloatType())
        return types.float32(x), codegen
    return None


@njit(inline="always")
def exp_neg(p):
    """exp(-p) in float32 for p >= 0 (relative error ~1e-7), branch-free so that loops
    over pixels vectorise: 2^t with t = -p log2(e) split into round(t) (exponent bits)
    and a degree-7 polynomial of the remainder.  Returns ~0 for p > 87."""
    t = max(p * LOG2E_NEG, T_LO)
    t = min(t, ZERO)
    n = np.float32(np.int32(t + F128_5)) - F128  # round(t); the +128 makes truncation a floor
    u = (t - n) * LN2
    poly = ONE + u * (ONE + u * (P2 + u * (P3 + u * (P4 + u * (P5 + u * (P6 + u * P7))))))
    return poly * _bits_to_f32(np.int32((n + F127) * F2_23))  # 2^n from its exponent bits


# --------------------------------------------------------------------------- projection


@njit(parallel=True, **_OPTS)
def project_nograd(means, quats, scales, opac_in, Rcw, tcw, fx, fy, cx, cy, W, H, near, far, antialiased,
                   xy, conic, opac, depth, radii):
    """EWA projection of all N Gaussians (float32).  radii[i] = 0 marks culled ones."""
    n = means.shape[0]
    # gsplat's principal point is ours + 0.5
    tanx = 0.5 * W / fx
    tany = 0.5 * H / fy
    lxp = (W - (cx + 0.5)) / fx + 0.3 * tanx
    lxn = (cx + 0.5) / fx + 0.3 * tanx
    lyp = (H - (cy + 0.5)) / fy + 0.3 * tany
    lyn = (cy + 0.5) / fy + 0.3 * tany
    for i in prange(n):
        mx, my, mz = means[i, 0], means[i, 1], means[i, 2]
        x = Rcw[0, 0] * mx + Rcw[0, 1] * my + Rcw[0, 2] * mz + tcw[0]
        y = Rcw[1, 0] * mx + Rcw[1, 1] * my + Rcw[1, 2] * mz + tcw[1]
        z = Rcw[2, 0] * mx + Rcw[2, 1] * my + Rcw[2, 2] * mz + tcw[2]
        depth[i] = z
        radii[i, 0] = 0
        radii[i, 1] = 0
        if not (z >= near and z <= far):
            continue
        qw, qx, qy, qz = quats[i, 0], quats[i, 1], quats[i, 2], quats[i, 3]
        qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw /= qn
        qx /= qn
        qy /= qn
        qz /= qn
        sx, sy, sz = scales[i, 0], scales[i, 1], scales[i, 2]
        # M = Rq * S (columns scaled)
        m00 = (1 - 2 * (qy * qy + qz * qz)) * sx
        m01 = 2 * (qx * qy - qw * qz) * sy
        m02 = 2 * (qx * qz + qw * qy) * sz
        m10 = 2 * (qx * qy + qw * qz) * sx
        m11 = (1 - 2 * (qx * qx + qz * qz)) * sy
        m12 = 2 * (qy * qz - qw * qx) * sz
        m20 = 2 * (qx * qz - qw * qy) * sx
        m21 = 2 * (qy * qz + qw * qx) * sy
        m22 = (1 - 2 * (qx * qx + qy * qy)) * sz
        # W = Rcw @ M, rows w0 w1 w2
        w00 = Rcw[0, 0] * m00 + Rcw[0, 1] * m10 + Rcw[0, 2] * m20
        w01 = Rcw[0, 0] * m01 + Rcw[0, 1] * m11 + Rcw[0, 2] * m21
        w02 = Rcw[0, 0] * m02 + Rcw[0, 1] * m12 + Rcw[0, 2] * m22
        w10 = Rcw[1, 0] * m00 + Rcw[1, 1] * m10 + Rcw[1, 2] * m20
        w11 = Rcw[1, 0] * m01 + Rcw[1, 1] * m11 + Rcw[1, 2] * m21
        w12 = Rcw[1, 0] * m02 + Rcw[1, 1] * m12 + Rcw[1, 2] * m22
        w20 = Rcw[2, 0] * m00 + Rcw[2, 1] * m10 + Rcw[2, 2] * m20
        w21 = Rcw[2, 0] * m01 + Rcw[2, 1] * m11 + Rcw[2, 2] * m21
        w22 = Rcw[2, 0] * m02 + Rcw[2, 1] * m12 + Rcw[2, 2] * m22
        rz = 1.0 / z
        tx = z * min(lxp, max(-lxn, x * rz))
        ty = z * min(lyp, max(-lyn, y * rz))
        j00 = fx * rz
        j02 = -fx * tx * rz * rz
        j11 = fy * rz
        j12 = -fy * ty * rz * rz
        a0 = j00 * w00 + j02 * w20
        a1 = j00 * w01 + j02 * w21
        a2 = j00 * w02 + j02 * w22
        b0 = j11 * w10 + j12 * w20
        b1 = j11 * w11 + j12 * w21
        b2 = j11 * w12 + j12 * w22
        c00 = a0 * a0 + a1 * a1 + a2 * a2
        c01 = a0 * b0 + a1 * b1 + a2 * b2
        c11 = b0 * b0 + b1 * b1 + b2 * b2
        det_orig = c00 * c11 - c01 * c01
        c00 += 0.3
        c11 += 0.3
        det = c00 * c11 - c01 * c01
        if not det > 0:
            continue
        o = opac_in[i]
        if antialiased:
            o = o * math.sqrt(max(0.0, det_orig / det))
        if o < ALPHA_THR:
            continue
        ext = min(3.33, math.sqrt(2.0 * math.log(o / ALPHA_THR)))
        rx = math.ceil(ext * math.sqrt(c00))
        ry = math.ceil(ext * math.sqrt(c11))
        if rx <= 0 and ry <= 0:
            continue
        u = fx * x * rz + cx
        v = fy * y * rz + cy
        if u + 0.5 + rx <= 0 or u + 0.5 - rx >= W or v + 0.5 + ry <= 0 or v + 0.5 - ry >= H:
            continue
        xy[i, 0] = u
        xy[i, 1] = v
        conic[i, 0] = c11 / det
        conic[i, 1] = -c01 / det
        conic[i, 2] = c00 / det
        opac[i] = o
        radii[i, 0] = np.int32(rx)
        radii[i, 1] = np.int32(ry)


# --------------------------------------------------------------------------- binning


@njit(parallel=True, **_OPTS)
def tile_rects(xy, radii, ntx, nty, rects, counts):
    """gsplat isect_tiles: tile box [x0,x1) x [y0,y1) of each Gaussian's pixel box."""
    n = xy.shape[0]
    for i in prange(n):
        rx = radii[i, 0]
        ry = radii[i, 1]
        if rx <= 0 or ry <= 0:
            rects[i, 0] = 0
            rects[i, 1] = 0
            rects[i, 2] = 0
            rects[i, 3] = 0
            counts[i] = 0
            continue
        gx = (np.float32(xy[i, 0]) + HALF) / np.float32(TS)
        gy = (np.float32(xy[i, 1]) + HALF) / np.float32(TS)
        trx = np.float32(rx) / np.float32(TS)
        try_ = np.float32(ry) / np.float32(TS)
        x0 = min(max(0, math.floor(gx - trx)), ntx)
        x1 = min(max(0, math.ceil(gx + trx)), ntx)
        y0 = min(max(0, math.floor(gy - try_)), nty)
        y1 = min(max(0, math.ceil(gy + try_)), nty)
        rects[i, 0] = x0
        rects[i, 1] = x1
        rects[i, 2] = y0
        rects[i, 3] = y1
        counts[i] = (x1 - x0) * (y1 - y0)


@njit(**_OPTS)
def radix_argsort_u32(keys):
    """Stable LSD radix argsort of uint32 keys (3 passes of 11 bits)."""
    n = keys.shape[0]
    idx = np.arange(n).astype(np.int32)
    tmp = np.empty(n, np.int32)
    k = keys.copy()
    ktmp = np.empty(n, np.uint32)
    for shift in (0, 11, 22):
        hist = np.zeros(2049, np.int64)
        for i in range(n):
            hist[((k[i] >> np.uint32(shift)) & np.uint32(2047)) + 1] += 1
        for b in range(2048):
            hist[b + 1] += hist[b]
        for i in range(n):
            d = (k[i] >> np.uint32(shift)) & np.uint32(2047)
            p = hist[d]
            hist[d] = p + 1
            tmp[p] = idx[i]
            ktmp[p] = k[i]
        idx, tmp = tmp, idx
        k, ktmp = ktmp, k
    return idx


@njit(parallel=True, **_OPTS)
def bin_gaussians(order, rects, ntx, ntiles, nchunks):
    """Scatter Gaussians (given in depth order) into per-tile lists, stable, in parallel.

    Returns tile_start [ntiles+1] (int64) and isect_ids [M] (int32)."""
    n = order.shape[0]
    cnt = np.zeros((nchunks, ntiles), np.int64)
    for c in prange(nchunks):
        lo = c * n // nchunks
        hi = (c + 1) * n // nchunks
        for j in range(lo, hi):
            g = order[j]
            x0, x1, y0, y1 = rects[g, 0], rects[g, 1], rects[g, 2], rects[g, 3]
            for ty in range(y0, y1):
                base = ty * ntx
                for tx in range(x0, x1):
                    cnt[c, base + tx] += 1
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
    for c in prange(nchunks):
        lo = c * n // nchunks
        hi = (c + 1) * n // nchunks
        for j in range(lo, hi):
            g = order[j]
            x0, x1, y0, y1 = rects[g, 0], rects[g, 1], rects[g, 2], rects[g, 3]
            for ty in range(y0, y1):
                base = ty * ntx
                for tx in range(x0, x1):
                    p = cnt[c, base + tx]
                    ids[p] = g
                    cnt[c, base + tx] = p + 1
    return tile_start, ids


@njit(parallel=True, **_OPTS)
def pack_gaussians(xy, conic, opac, feat, pack):
    """Fill the packed per-Gaussian rows (see module doc)."""
    n = xy.shape[0]
    for i in prange(n):
        A = np.float32(conic[i, 0])
        B = np.float32(conic[i, 1])
        C = np.float32(conic[i, 2])
        o = np.float32(opac[i])
        detc = A * C - B * B
        q = np.float32(0.0)
        if o >= ALPHA_THR:
            q = np.float32(2.0 * math.log(o / ALPHA_THR))
            q = q * np.float32(1.001) + np.float32(0.05)  # margin: superset of alpha >= 1/255
        pack[i, 0] = xy[i, 0]
        pack[i, 1] = xy[i, 1]
        pack[i, 2] = A
        pack[i, 3] = B
        pack[i, 4] = C
        pack[i, 5] = o
        pack[i, 6] = q
        if A > 0 and detc > 0:
            pack[i, 7] = ONE / A
            pack[i, 8] = detc
        else:  # degenerate: no span pruning
            pack[i, 7] = ZERO
            pack[i, 8] = ZERO
        pack[i, 9] = feat[i, 0]
        pack[i, 10] = feat[i, 1]
        pack[i, 11] = feat[i, 2]
        pack[i, 12] = feat[i, 3]
        pack[i, 13] = ZERO
        pack[i, 14] = ZERO
        pack[i, 15] = ZERO


# --------------------------------------------------------------------------- compositing


@njit(inline="always")
def _rows(pk, y0, y1):
    """Row range [r0, r1] of the Gaussian's ellipse, clipped to [y0, y1)."""
    my = pk[1]
    invA = pk[7]
    if invA > 0:
        ry = math.sqrt(pk[6] * pk[2] / pk[8])  # sqrt(q * cov_yy), cov_yy = A / detc
        r0 = max(y0, math.ceil(my - ry))
        r1 = min(y1 - 1, math.floor(my + ry))
    else:
        r0 = y0
        r1 = y1 - 1
    return r0, r1


@njit(inline="always")
def _span(pk, dy, x0, x1):
    """Pixel span [c0, c1] of the ellipse in a row at offset dy (= my - py)."""
    invA = pk[7]
    if invA > 0:
        disc = pk[6] * pk[2] - pk[8] * dy * dy
        if disc < 0:
            return 1, 0
        hw = math.sqrt(disc) * invA
        cen = pk[0] + pk[3] * dy * invA
        c0 = max(x0, math.ceil(cen - hw))
        c1 = min(x1 - 1, math.floor(cen + hw))
        return c0, c1
    return x0, x1 - 1


def make_schedule(tile_cost, nworkers):
    """Static balanced schedule: tiles sorted by estimated cost, dealt to the workers in
    snake order (0,1,..,n-1,n-1,..,0,...).  Returns (sched [ntiles], wstart [nw+1])."""
    nt = tile_cost.shape[0]
    order = np.argsort(-tile_cost, kind="stable").astype(np.int64)
    pos = np.arange(nt)
    rnd = pos // nworkers
    r = pos % nworkers
    worker = np.where(rnd % 2 == 0, r, nworkers - 1 - r)
    by_w = np.argsort(worker, kind="stable")
    sched = order[by_w]
    wstart = np.zeros(nworkers + 1, np.int64)
    wstart[1:] = np.cumsum(np.bincount(worker, minlength=nworkers))
    return sched, wstart


@njit(parallel=True, **_OPTS)
def raster_fwd(tlist, wstart, tile_start, ids, pack, W, H, ntx, out_feat, out_T, out_last, tile_evals):
    """Front-to-back compositing of 4 channels (rgb + z) per 16x16 tile.

    out_feat [H,W,4], out_T [H,W] final transmittance, out_last [H,W] int32 index (into
    ids) of the last Gaussian composited at the pixel, -1 if none."""
    nw = wstart.shape[0] - 1
    for w in prange(nw):
        st = np.empty((7, TS, TS), np.float32)
        for j in range(wstart[w], wstart[w + 1]):
            t = tlist[j]
            tile_evals[t] = _tile_fwd(t, tile_start, ids, pack, W, H, ntx, out_feat, out_T, out_last, st)


@njit(**_OPTS)
def _tile_fwd(t, tile_start, ids, pack, W, H, ntx, out_feat, out_T, out_last, st):
    """One tile.  ``st`` [7,16,16] float32 scratch: planes T, last, acc r g b z, and the
    pixel x coordinates (plane 6, row 0).  T < 0 marks a finished pixel (|T| is its
    final transmittance); pixels outside the image start finished.  ``last`` holds the
    index of the last composited Gaussian relative to the tile start (exact in float32).
    Each Gaussian is applied to full 16-pixel rows (one branch-free SIMD pass per row)
    of the rows its ellipse covers."""
    ty = t // ntx
    tx = t - ty * ntx
    x0 = tx * TS
    y0 = ty * TS
    x1 = min(x0 + TS, W)
    y1 = min(y0 + TS, H)
    k0 = tile_start[t]
    for l in range(TS):
        st[6, 0, l] = np.float32(x0 + l)
    for r in range(TS):
        for l in range(TS):
            inside = (y0 + r < y1) and (x0 + l < x1)
            st[0, r, l] = ONE if inside else -ONE
            st[1, r, l] = -ONE
            st[2, r, l] = ZERO
            st[3, r, l] = ZERO
            st[4, r, l] = ZERO
            st[5, r, l] = ZERO
    pxs = st[6, 0]
    nev = 0
    for k in range(k0, tile_start[t + 1]):
        if (k - k0) % 8 == 0 and k > k0:  # whole tile finished?
            alive = False
            for r in range(TS):
                for l in range(TS):
                    alive |= st[0, r, l] > ZERO
            if not alive:
                break
        g = ids[k]
        mx = pack[g, 0]
        my = pack[g, 1]
        A = pack[g, 2]
        B = pack[g, 3]
        C = pack[g, 4]
        o = pack[g, 5]
        cr = pack[g, 9]
        cg = pack[g, 10]
        cb = pack[g, 11]
        cz = pack[g, 12]
        kf = np.float32(k - k0)
        r0, r1 = _rows(pack[g], y0, y1)
        for py in range(r0, r1 + 1):
            dy = my - np.float32(py)
            c0, c1 = _span(pack[g], dy, x0, x1)
            if c1 < c0:
                continue
            nev += TS
            cdd = C * dy * dy
            r = py - y0
            Tr = st[0, r]
            Lr = st[1, r]
            a0 = st[2, r]
            a1 = st[3, r]
            a2 = st[4, r]
            a3 = st[5, r]
            for l in range(TS):
                dx = mx - pxs[l]
                power = HALF * (A * dx * dx + cdd) + B * dx * dy
                a = min(ALPHA_MAX, o * exp_neg(power))
                Tp = Tr[l]
                nT = Tp * (ONE - a)
                valid = (power >= ZERO) & (a >= ALPHA_THR) & (Tp > ZERO)
                cf = np.float32(valid & (nT > T_MIN))
                sf = np.float32(valid & (nT <= T_MIN))
                w = (a * Tp) * cf
                a0[l] += w * cr
                a1[l] += w * cg
                a2[l] += w * cb
                a3[l] += w * cz
                # composited: nT; stopped here: -Tp (finished); otherwise unchanged (exact)
                Tr[l] = Tp * (ONE - cf - sf - sf) + cf * nT
                Lr[l] = Lr[l] + cf * (kf - Lr[l])
    for py in range(y0, y1):
        for px in range(x0, x1):
            r = py - y0
            l = px - x0
            out_feat[py, px, 0] = st[2, r, l]
            out_feat[py, px, 1] = st[3, r, l]
            out_feat[py, px, 2] = st[4, r, l]
            out_feat[py, px, 3] = st[5, r, l]
            out_T[py, px] = abs(st[0, r, l])
            lf = st[1, r, l]
            out_last[py, px] = np.int32(k0 + np.int64(lf)) if lf >= ZERO else -1
    return nev


@njit(parallel=True, **_OPTS)
def raster_bwd(tlist, wstart, tile_start, ids, pack, W, H, ntx, out_T, out_last, v_feat, v_alpha, n):
    """Back-to-front gradient pass.  Returns per-Gaussian grads [n, NG] (see NG)."""
    nw = wstart.shape[0] - 1
    buf = np.zeros((nw, n, NG), np.float32)
    for w in prange(nw):
        T = np.empty(TS * TS, np.float32)
        Tf = np.empty(TS * TS, np.float32)
        S = np.empty((TS * TS, 4), np.float32)
        vF = np.empty((TS * TS, 4), np.float32)
        vA = np.empty(TS * TS, np.float32)
        last = np.empty(TS * TS, np.int32)
        bw = buf[w]
        for j in range(wstart[w], wstart[w + 1]):
            _tile_bwd(tlist[j], tile_start, ids, pack, W, H, ntx, out_T, out_last, v_feat, v_alpha,
                      T, Tf, S, vF, vA, last, bw)
    out = buf[0]
    for tt in range(1, nw):
        b = buf[tt]
        for i in prange(n):
            for j in range(NG):
                out[i, j] += b[i, j]
    return out


@njit(**_OPTS)
def _tile_bwd(t, tile_start, ids, pack, W, H, ntx, out_T, out_last, v_feat, v_alpha, T, Tf, S, vF, vA, last, bw):
    ty = t // ntx
    tx = t - ty * ntx
    x0 = tx * TS
    y0 = ty * TS
    x1 = min(x0 + TS, W)
    y1 = min(y0 + TS, H)
    S[:] = ZERO
    last[:] = -1
    kmax = -1
    for py in range(y0, y1):
        for px in range(x0, x1):
            p = (py - y0) * TS + (px - x0)
            T[p] = out_T[py, px]
            Tf[p] = out_T[py, px]
            last[p] = out_last[py, px]
            kmax = max(kmax, out_last[py, px])
            vF[p, 0] = v_feat[py, px, 0]
            vF[p, 1] = v_feat[py, px, 1]
            vF[p, 2] = v_feat[py, px, 2]
            vF[p, 3] = v_feat[py, px, 3]
            vA[p] = v_alpha[py, px]
    if kmax < 0:
        return
    for k in range(kmax, tile_start[t] - 1, -1):
        g = ids[k]
        pk = pack[g]
        mx = pk[0]
        my = pk[1]
        A = pk[2]
        B = pk[3]
        C = pk[4]
        o = pk[5]
        cr = pk[9]
        cg = pk[10]
        cb = pk[11]
        cz = pk[12]
        gmx = ZERO
        gmy = ZERO
        gA = ZERO
        gB = ZERO
        gC = ZERO
        go = ZERO
        gr = ZERO
        gg = ZERO
        gb = ZERO
        gz = ZERO
        amx = ZERO
        amy = ZERO
        hit = False
        r0, r1 = _rows(pk, y0, y1)
        for py in range(r0, r1 + 1):
            dy = my - np.float32(py)
            c0, c1 = _span(pk, dy, x0, x1)
            rowb = (py - y0) * TS - x0
            for px in range(c0, c1 + 1):
                p = rowb + px
                if k > last[p]:
                    continue
                dx = mx - np.float32(px)
                power = HALF * (A * dx * dx + C * dy * dy) + B * dx * dy
                if power < ZERO:
                    continue
                vis = math.exp(-power)
                a = min(ALPHA_MAX, o * vis)
                if a < ALPHA_THR:
                    continue
                hit = True
                ra = ONE / (ONE - a)
                Tp = T[p] * ra
                T[p] = Tp
                w = a * Tp
                f0 = vF[p, 0]
                f1 = vF[p, 1]
                f2 = vF[p, 2]
                f3 = vF[p, 3]
                gr += w * f0
                gg += w * f1
                gb += w * f2
                gz += w * f3
                va = ((cr * Tp - S[p, 0] * ra) * f0 + (cg * Tp - S[p, 1] * ra) * f1
                      + (cb * Tp - S[p, 2] * ra) * f2 + (cz * Tp - S[p, 3] * ra) * f3
                      + Tf[p] * ra * vA[p])
                S[p, 0] += w * cr
                S[p, 1] += w * cg
                S[p, 2] += w * cb
                S[p, 3] += w * cz
                if o * vis <= ALPHA_MAX:
                    vs = -a * va
                    go += vis * va
                    gA += HALF * dx * dx * vs
                    gB += dx * dy * vs
                    gC += HALF * dy * dy * vs
                    vmx = (A * dx + B * dy) * vs
                    vmy = (B * dx + C * dy) * vs
                    gmx += vmx
                    gmy += vmy
                    amx += abs(vmx)
                    amy += abs(vmy)
        if hit:
            bg = bw[g]
            bg[0] += gmx
            bg[1] += gmy
            bg[2] += gA
            bg[3] += gB
            bg[4] += gC
            bg[5] += go
            bg[6] += gr
            bg[7] += gg
            bg[8] += gb
            bg[9] += gz
            bg[10] += amx
            bg[11] += amy
