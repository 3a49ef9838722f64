"""CPU backend: numba projection (with its VJP) + numba tile compositing (forward/backward).

Pipeline of one call:
  1. numba projection of all N Gaussians (float64 inside): depth, radii, conics, culling;
  2. when a gradient is needed, the visible subset goes through ProjectGaussians, whose
     backward is the numba VJP of the projection (means, quats, scales, opacities,
     T_cam_world); SH colours are evaluated in torch (autograd);
  3. binning: tile box per Gaussian, one stable radix sort by depth, one parallel
     stable scatter into per-tile lists (so every tile list is depth ordered);
  4. numba compositing of rgb + z (4 channels) per tile, statically balanced over the
     worker threads; backward is the matching back-to-front pass.
"""

from __future__ import annotations

from typing import Optional

import numba
import numpy as np
import torch
from torch import Tensor

from . import _kernels as K
from .sh import gaussian_rgb
from .types import TILE_SIZE, Camera, Gaussians, Render, infer_sh_degree


class _Binning:
    """Per-call tile lists and schedule (numpy)."""

    __slots__ = ("tile_start", "ids", "order", "sched", "wstart", "ntx", "nty", "W", "H", "n_isect", "n_evals")

    def __init__(self, xy: np.ndarray, radii: np.ndarray, depth: np.ndarray, W: int, H: int):
        n = xy.shape[0]
        self.W, self.H = W, H
        self.ntx = (W + TILE_SIZE - 1) // TILE_SIZE
        self.nty = (H + TILE_SIZE - 1) // TILE_SIZE
        ntiles = self.ntx * self.nty
        nw = max(1, numba.get_num_threads())
        rects = np.empty((n, 4), np.int32)
        counts = np.empty(n, np.int64)
        if n:
            K.tile_rects(xy, radii, self.ntx, self.nty, rects, counts)
            keys = np.ascontiguousarray(depth, dtype=np.float32).view(np.uint32)  # depth > 0: bits are monotone
            self.order = K.radix_argsort_u32(keys)
            self.tile_start, self.ids = K.bin_gaussians(rects[self.order], self.ntx, ntiles, nw * 4)
        else:
            self.order = np.zeros(0, np.int32)
            self.tile_start = np.zeros(ntiles + 1, np.int64)
            self.ids = np.zeros(0, np.int32)
        self.n_isect = int(self.tile_start[-1])
        self.n_evals = 0
        self.sched, self.wstart = K.make_schedule(np.diff(self.tile_start), nw)


def _composite_fwd(b: _Binning, pack: np.ndarray):
    H, W = b.H, b.W
    feat = np.empty((H, W, 4), np.float32)
    T = np.empty((H, W), np.float32)
    last = np.empty((H, W), np.int32)
    evals = np.zeros(b.ntx * b.nty, np.int64)
    K.raster_fwd(b.sched, b.wstart, b.tile_start, b.ids, pack, W, H, b.ntx, feat, T, last, evals)
    b.n_evals = int(evals.sum())
    return feat, T, last


def _pack(xy, conic, opac, feat, order) -> np.ndarray:
    """Packed rows (see _kernels) in depth order (one 64-byte row gather)."""
    pack = np.empty((xy.shape[0], K.PK), np.float32)
    if xy.shape[0]:
        K.pack_gaussians(xy, conic, opac, feat, pack)
        pack = K.permute_rows(pack, order)
    return pack


def _np(t: Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().to(torch.float32).cpu().numpy())


class _AbsGradHolder:
    __slots__ = ("target", "vis_idx", "n")

    def __init__(self, target: Tensor, vis_idx: Tensor, n: int):
        self.target, self.vis_idx, self.n = target, vis_idx, n


class RasterizeTiles(torch.autograd.Function):
    """(means2d [n,2], conics [n,3], opacities [n], feats [n,4]) -> (feat image [H,W,4],
    alpha [H,W]), with the binning fixed (non-differentiable)."""

    @staticmethod
    def forward(ctx, xy, conic, opac, feat, binning: _Binning, holder: Optional[_AbsGradHolder]):
        pack = _pack(_np(xy), _np(conic), _np(opac), _np(feat), binning.order)
        img, T, last = _composite_fwd(binning, pack)
        ctx.binning, ctx.pack, ctx.T, ctx.last, ctx.holder = binning, pack, T, last, holder
        ctx.n = xy.shape[0]
        img_t = torch.from_numpy(img)
        alpha_t = torch.from_numpy(1.0 - T)
        return img_t, alpha_t

    @staticmethod
    def backward(ctx, v_img, v_alpha):
        b: _Binning = ctx.binning
        n = ctx.n
        v_img = np.zeros((b.H, b.W, 4), np.float32) if v_img is None else _np(v_img)
        v_alpha = np.zeros((b.H, b.W), np.float32) if v_alpha is None else _np(v_alpha)
        if n == 0:
            g = np.zeros((0, K.NG), np.float32)
        else:
            g_rank = K.raster_bwd(b.sched, b.wstart, b.tile_start, b.ids, ctx.pack, b.W, b.H, b.ntx,
                                  ctx.T, ctx.last, v_img, v_alpha, n)
            g = np.empty_like(g_rank)
            g[b.order] = g_rank  # packed rows are in depth order
        g = torch.from_numpy(g)
        h = ctx.holder
        if h is not None:
            ab = torch.zeros(1, h.n, 2, dtype=torch.float32)
            ab[0, h.vis_idx] = g[:, 10:12]
            h.target.absgrad = ab
        ctx.pack = ctx.T = ctx.last = ctx.binning = ctx.holder = None
        return g[:, 0:2], g[:, 2:5], g[:, 5], g[:, 6:10], None, None


class ProjectGaussians(torch.autograd.Function):
    """numba EWA projection of the visible Gaussians with a hand-written VJP:
    (means, quats, scales, opacities, T_cam_world) -> (means2d, conics, opacities_eff, z).
    The forward values were computed by the detached projection already (passed in)."""

    @staticmethod
    def forward(ctx, means, quats, scales, opac, Tcw, cam_args, fwd_vals):
        ctx.cam_args = cam_args
        ctx.inputs = tuple(_np(t) for t in (means, quats, scales, opac))
        xy, conic, op, z = (torch.from_numpy(v) for v in fwd_vals)
        return xy, conic, op, z

    @staticmethod
    def backward(ctx, v_xy, v_conic, v_op, v_z):
        means, quats, scales, opac = ctx.inputs
        n = means.shape[0]
        R64, t64, fx, fy, cx, cy, W, H, aa = ctx.cam_args

        def arr(v, shape):
            return np.zeros(shape, np.float32) if v is None else _np(v)

        g_m = np.zeros((n, 3))
        g_q = np.zeros((n, 4))
        g_s = np.zeros((n, 3))
        g_o = np.zeros(n)
        g_Rt = np.zeros((n, 12))
        if n:
            K.project_bwd(means, quats, scales, opac, R64, t64, fx, fy, cx, cy, W, H, aa,
                          arr(v_xy, (n, 2)), arr(v_conic, (n, 3)), arr(v_op, (n,)), arr(v_z, (n,)),
                          g_m, g_q, g_s, g_o, g_Rt)
        gT = torch.zeros(4, 4, dtype=torch.float32)
        s = g_Rt.sum(0)
        gT[:3, :3] = torch.from_numpy(s[:9].reshape(3, 3)).float()
        gT[:3, 3] = torch.from_numpy(s[9:]).float()
        ctx.inputs = None
        f = lambda a: torch.from_numpy(a).float()  # noqa: E731
        return f(g_m), f(g_q), f(g_s), f(g_o), gT, None, None


def rasterize_cpu(
    gaussians: Gaussians,
    camera: Camera,
    *,
    background: Optional[Tensor] = None,
    mode: str = "classic",
    sh_degree: Optional[int] = None,
) -> Render:
    if mode not in ("classic", "antialiased"):
        raise ValueError(f"unknown mode {mode!r}")
    g, cam = gaussians, camera
    W, H = int(cam.width), int(cam.height)
    deg = infer_sh_degree(g.colors, sh_degree)
    f32 = torch.float32
    means, quats, scales = g.means.to(f32), g.quats.to(f32), g.scales.to(f32)
    opac, colors = g.opacities.to(f32), g.colors.to(f32)
    Tcw, Kmat = cam.T_cam_world.to(f32), cam.K.detach().to(f32).cpu()
    N = means.shape[0]
    tensors = (means, quats, scales, opac, colors, Tcw)
    need_grad = torch.is_grad_enabled() and any(t.requires_grad for t in tensors)

    # 1. detached projection of everything (numba)
    Tn = Tcw.detach().to(torch.float64).cpu().numpy()
    xy = np.zeros((N, 2), np.float32)
    conic = np.zeros((N, 3), np.float32)
    op_eff = np.zeros(N, np.float32)
    depth = np.zeros(N, np.float32)
    radii = np.zeros((N, 2), np.int32)
    R64, t64 = np.ascontiguousarray(Tn[:3, :3]), np.ascontiguousarray(Tn[:3, 3])
    fx, fy, cx, cy = float(Kmat[0, 0]), float(Kmat[1, 1]), float(Kmat[0, 2]), float(Kmat[1, 2])
    if N:
        K.project_nograd(_np(means), _np(quats), _np(scales), _np(opac), R64, t64, fx, fy, cx, cy, W, H,
                         float(cam.near), float(cam.far), mode == "antialiased", xy, conic, op_eff, depth, radii)
    vis_np = np.flatnonzero(radii[:, 0] > 0)
    vis_idx = torch.from_numpy(vis_np.astype(np.int64))
    n = vis_np.shape[0]
    radii_t = torch.from_numpy(radii)
    depths_t = torch.from_numpy(depth)

    xy_v, rad_v, z_v = xy[vis_np], radii[vis_np], depth[vis_np]
    binning = _Binning(xy_v, rad_v, z_v, W, H)

    bg = None if background is None else background.to(f32).reshape(3)
    if need_grad:
        sel = lambda t: t.index_select(0, vis_idx)  # noqa: E731
        # numba projection (float64 inside: the 2D covariance and its determinant lose
        # digits to cancellation for thin Gaussians in float32) with its own VJP
        cam_args = (R64, t64, fx, fy, cx, cy, W, H, mode == "antialiased")
        fwd_vals = (xy[vis_np], conic[vis_np], op_eff[vis_np], depth[vis_np])
        m2d_v, conics_v, op_v, z_t = ProjectGaussians.apply(sel(means), sel(quats), sel(scales), sel(opac), Tcw,
                                                            cam_args, fwd_vals)
        means2d_b = torch.zeros(1, N, 2, dtype=f32).index_copy(1, vis_idx, m2d_v[None])
        means2d = means2d_b[0]
        xy_in = means2d.index_select(0, vis_idx)
        rgb_v = gaussian_rgb(sel(colors), sel(means), Tcw, deg)
        feat_v = torch.cat([rgb_v, z_t[:, None]], -1)
        holder = _AbsGradHolder(means2d_b, vis_idx, N)
        img, alpha = RasterizeTiles.apply(xy_in, conics_v, op_v, feat_v, binning, holder)
        conics_out = torch.zeros(1, N, 3, dtype=f32).index_copy(1, vis_idx, conics_v.detach()[None])
        opac_out = torch.zeros(1, N, dtype=f32).index_copy(1, vis_idx, op_v.detach()[None])
    else:
        with torch.no_grad():
            if deg is None:
                rgb_v = colors.index_select(0, vis_idx)
            else:
                rgb_v = gaussian_rgb(colors.index_select(0, vis_idx), means.index_select(0, vis_idx), Tcw, deg)
            feat_np = np.empty((n, 4), np.float32)
            feat_np[:, :3] = _np(rgb_v)
            feat_np[:, 3] = z_v
            pack = _pack(xy_v, conic[vis_np], op_eff[vis_np], feat_np, binning.order)
            img_np, T_np, _ = _composite_fwd(binning, pack)
            img = torch.from_numpy(img_np)
            alpha = torch.from_numpy(1.0 - T_np)
            means2d = torch.from_numpy(xy)
            means2d_b = means2d[None]
            conics_out = torch.from_numpy(conic)[None]
            opac_out = torch.from_numpy(op_eff)[None]

    rgb = img[..., :3]
    if bg is not None:
        rgb = rgb + (1.0 - alpha)[..., None] * bg
    depth_img = torch.where(alpha > 0, img[..., 3] / torch.clamp(alpha, min=1e-10), torch.zeros_like(alpha))
    return Render(
        rgb=rgb,
        depth=depth_img,
        alpha=alpha,
        means2d=means2d,
        radii=radii_t.max(dim=-1).values,
        depths=depths_t,
        info=dict(
            means2d=means2d_b,
            radii=radii_t[None],
            width=W,
            height=H,
            n_cameras=1,
            gaussian_ids=None,
            camera_ids=None,
            depths=depths_t[None],
            conics=conics_out,
            opacities=opac_out,
            tile_size=TILE_SIZE,
            tile_width=binning.ntx,
            tile_height=binning.nty,
            n_isect=binning.n_isect,
            n_evals=binning.n_evals,  # (Gaussian, pixel) pairs visited by the forward kernel
            backend="cpu",
        ),
    )
