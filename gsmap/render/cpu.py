"""CPU backend: numba projection, binning and tile compositing, forward and backward.

Pipeline of one call (numba kernels, no torch math on the hot path):
  1. project_nograd: EWA projection of all N Gaussians (float64 inside): means2d, conics,
     effective opacities, depths, radii (0 = culled);
  2. binning: one radix argsort of the visible depths, their tile boxes and, per 8-column
     strip, the rows their ellipses meet, one parallel stable scatter of Gaussian indices
     into per-tile lists of the tiles they reach, each with the half rows to visit (the
     compositing reads the projection's 64-byte rows in place), a balanced static tile
     schedule;
  3. raster_fwd: rgb + z compositing per tile, writing rgb, expected depth and alpha, and
     for the backward the final transmittance, the last composited Gaussian per pixel
     and which tile halves each intersection composited in;
  4. with gradients, two autograd nodes wrap the values computed above:
     _Project (means, quats, scales, opacities, T_cam_world) -> (means2d [N,2],
     geom [N,5]: conic, effective opacity and z per Gaussian) and _Composite
     (means2d as gsplat's [1,N,2] view, geom, colours, background) -> (rgb, depth, alpha).  Their backwards are
     raster_bwd (back to front per tile) and project_bwd (the VJP of step 1); both write
     straight into [N,...] gradient arrays, so no gather/scatter runs in torch.
SH colours are evaluated in torch (autograd) on the visible Gaussians only.
"""

from __future__ import annotations

import weakref
from typing import Optional

from ._numba_startup import preload_cython_blas

preload_cython_blas()  # before numba's first cache load: see _numba_startup

import numba  # noqa: E402
import numpy as np
import torch
from torch import Tensor

from . import _alloc as A
from . import _kernels as K
from .sh import gaussian_rgb
from .types import TILE_SIZE, Camera, Gaussians, Render, infer_sh_degree

A.keep_freed_memory()  # every call's arrays (and the caller's torch tensors) reuse pages: _alloc


def _f32(t: Tensor) -> np.ndarray:
    """float32 C-contiguous numpy view of a CPU tensor (a copy only when needed)."""
    return np.ascontiguousarray(t.detach().to(torch.float32).cpu().numpy())


class _Frame:
    """What one call computed (numpy) and its backward reads; holds no tensors, so the
    autograd nodes that keep it form no reference cycle."""

    __slots__ = ("W", "H", "N", "ntx", "nty", "nw", "cam", "rows", "radii", "vis", "order", "perm", "tile_start", "ids",
                 "slots", "spans", "sched", "wstart", "colors_per_visible", "bg", "rgb", "depth_img", "alpha", "aux",
                 "flags", "evals")

    @property
    def n_isect(self) -> int:
        return int(self.tile_start[-1])

    @property
    def n_evals(self) -> int:
        """(Gaussian, pixel) pairs the forward visited."""
        return int(self.evals.sum())


def _project(means, quats, scales, opac, colors, cam_args, near, far, N) -> _Frame:
    """Step 1 for all N Gaussians into rows [N,PK] (means2d, conic, effective opacity,
    depth, colour from colors [N,3] unless it is empty, ellipse extents) and radii [N,2].
    cam_args = (R [3,3] f64, t [3] f64, fx, fy, cx, cy, W, H, antialiased)."""
    W, H = cam_args[6], cam_args[7]
    rows = A.empty_lines((N, K.PK), np.float32)  # a Gaussian's row is one cache line
    radii = A.empty((N, 2), np.int32)
    if N:
        R64, t64, fx, fy, cx, cy, _, _, aa = cam_args
        K.project_nograd(means, quats, scales, opac, R64, t64, fx, fy, cx, cy, W, H, near, far, aa, colors,
                         rows, radii)
    return _frame(rows, radii, W, H, cam_args)


def frame_from_projection(xy, conic, op, depth, radii, W, H) -> _Frame:
    """A frame from already projected Gaussians (tests): xy [N,2], conic [N,3], op [N],
    depth [N] float32, radii [N,2] int32 (0 = culled); colours come with _bin."""
    rows = A.empty_lines((xy.shape[0], K.PK), np.float32)
    K.rows_from_projection(xy, conic, op, depth, rows)
    return _frame(rows, radii, W, H, None)


def _frame(rows, radii, W, H, cam_args) -> _Frame:
    fr = _Frame()
    fr.W, fr.H, fr.N, fr.cam = W, H, rows.shape[0], cam_args
    fr.ntx = (W + TILE_SIZE - 1) // TILE_SIZE
    fr.nty = (H + TILE_SIZE - 1) // TILE_SIZE
    fr.rows, fr.radii = rows, radii
    fr.nw = max(1, numba.get_num_threads())  # workers of every stage of the call
    fr.vis, keys = K.visible_depth_keys(radii, rows, fr.nw)
    fr.order = K.radix_argsort_u32(keys, fr.nw)
    return fr


def _bin(fr: _Frame, colors: np.ndarray, colors_per_visible: bool) -> None:
    """Step 2: per-tile lists of the visible Gaussians in depth order (the compositing reads
    fr.rows in place).  colors [n,3] in the order of fr.vis when colors_per_visible (written
    into the rows' colour columns; otherwise the rows hold the colours already)."""
    fr.colors_per_visible = colors_per_visible
    fr.tile_start, fr.ids, fr.slots, fr.spans, fr.perm = K.bin_gaussians(
        fr.vis, fr.order, fr.rows, fr.radii, colors, colors_per_visible, fr.W, fr.H, fr.ntx, fr.nty, fr.nw * 4)
    fr.sched, fr.wstart = K.make_schedule(np.diff(fr.tile_start), fr.nw)


def _composite(fr: _Frame, bg: np.ndarray, for_backward: bool = True) -> None:
    """Step 3: rgb [H,W,3] (+ (1 - alpha) bg), expected depth [H,W], alpha [H,W]; and
    for_backward the per-tile planes the backward starts from (raster_fwd's aux)."""
    H, W = fr.H, fr.W
    fr.bg = bg
    fr.rgb = A.empty((H, W, 3), np.float32)
    fr.depth_img = A.empty((H, W), np.float32)
    fr.alpha = A.empty((H, W), np.float32)
    ntiles = fr.ntx * fr.nty
    # a tile's planes on whole cache lines (3 KiB each)
    fr.aux = A.empty_lines((ntiles, K.NAUX * TILE_SIZE * TILE_SIZE), np.float32) if for_backward else \
        np.zeros((0, 0), np.float32)
    fr.flags = A.zeros(fr.ids.shape[0], np.uint8)
    evals = np.zeros(ntiles, np.int64)
    K.raster_fwd(fr.sched, fr.wstart, fr.tile_start, fr.ids, fr.spans, fr.rows, W, H, fr.ntx, bg, fr.rgb, fr.depth_img,
                 fr.alpha, fr.aux, fr.flags, evals)
    fr.evals = evals  # per tile: the backward's schedule follows them (the list lengths do not)


class _Project(torch.autograd.Function):
    """(means [N,3], quats [N,4], scales [N,3], opacities [N], T_cam_world [4,4]) ->
    (means2d [N,2], geom [N,5] = conic A B C, effective opacity, z); views of the rows
    _project computed; the backward is the numba VJP."""

    @staticmethod
    def forward(ctx, means, quats, scales, opac, Tcw, fr: _Frame):
        ctx.set_materialize_grads(False)
        ctx.save_for_backward(means, quats, scales, opac)
        ctx.fr = fr
        rows = torch.from_numpy(fr.rows)
        return rows[:, K.P_MX:K.P_MY + 1], rows[:, K.P_A:K.P_Z + 1]

    @staticmethod
    def backward(ctx, v_means2d, v_geom):
        fr: _Frame = ctx.fr
        means, quats, scales, opac = (_f32(t) for t in ctx.saved_tensors)
        N, n = fr.N, fr.perm.shape[0]
        R64, t64, fx, fy, cx, cy, W, H, aa = fr.cam
        run = n > 0 and (v_means2d is not None or v_geom is not None)
        new = A.empty if run else A.zeros  # the kernel writes every row, zeros for the culled
        g_m = new((N, 3), np.float32)
        g_q = new((N, 4), np.float32)
        g_s = new((N, 3), np.float32)
        g_o = new(N, np.float32)
        g_pose = np.zeros((K.NCH_POSE, 12))
        if run:
            v_xy = A.zeros((N, 2), np.float32) if v_means2d is None else _f32(v_means2d.reshape(N, 2))
            v_g = A.zeros((N, 5), np.float32) if v_geom is None else _f32(v_geom)
            K.project_bwd(means, quats, scales, opac, R64, t64, fx, fy, cx, cy, W, H, aa, fr.vis, v_xy, v_g,
                          g_m, g_q, g_s, g_o, g_pose)
        gT = None
        if ctx.needs_input_grad[4]:  # the pose: d/dR row-major, then d/dt, in [4,4] (numpy: no torch indexing)
            s = g_pose.sum(0)
            g = np.zeros((4, 4), np.float32)
            g[:3, :3] = s[:9].reshape(3, 3)
            g[:3, 3] = s[9:]
            gT = torch.from_numpy(g)
        f = torch.from_numpy
        return f(g_m), f(g_q), f(g_s), f(g_o), gT, None


class _Composite(torch.autograd.Function):
    """(means2d [1,N,2] or [N,2], geom [N,5], colours [N,3] or [n_vis,3], background [3] or None) ->
    (rgb [H,W,3], depth [H,W], alpha [H,W]), with the binning of _bin fixed."""

    @staticmethod
    def forward(ctx, means2d, geom, colors, bg, fr: _Frame, absgrad: bool):
        ctx.set_materialize_grads(False)
        ctx.fr = fr
        ctx.ncol = colors.shape[0]
        ctx.xy_shape = means2d.shape
        ctx.bg_grad = bg is not None and bg.requires_grad
        ctx.target = weakref.ref(means2d) if absgrad else None  # gets .absgrad in the backward
        return torch.from_numpy(fr.rgb), torch.from_numpy(fr.depth_img), torch.from_numpy(fr.alpha)

    @staticmethod
    def backward(ctx, v_rgb, v_depth, v_alpha):
        fr: _Frame = ctx.fr
        H, W, N, n = fr.H, fr.W, fr.N, fr.perm.shape[0]
        v_rgb = A.zeros((H, W, 3), np.float32) if v_rgb is None else _f32(v_rgb)
        v_depth = A.zeros((H, W), np.float32) if v_depth is None else _f32(v_depth)
        v_alpha = np.zeros((0, 0), np.float32) if v_alpha is None else _f32(v_alpha)  # [0,0]: alpha unused
        new = A.empty if n else A.zeros  # the kernel writes every row, zeros for the culled
        g_xy = new((N, 2), np.float32)
        g_abs = None if ctx.target is None else new((N, 2), np.float32)
        g_geom = new((N, 5), np.float32)
        g_col = new((ctx.ncol, 3), np.float32)
        if n:
            # the backward's cost per tile follows the pairs the forward visited, not the list
            # lengths; scheduled here, so that forward-only renders skip it
            sched, wstart = K.make_schedule(fr.evals, fr.nw)
            K.raster_bwd(sched, wstart, fr.tile_start, fr.ids, fr.slots, fr.spans, fr.rows, W, H, fr.ntx,
                         fr.bg, fr.aux, fr.flags, v_rgb, v_depth, v_alpha, fr.vis,
                         fr.colors_per_visible, g_xy, g_abs, g_geom, g_col)
        target = None if ctx.target is None else ctx.target()
        if target is not None:
            target.absgrad = torch.from_numpy(g_abs).unsqueeze(0)  # gsplat's absgrad, [1,N,2]
        g_bg = None
        if ctx.bg_grad:  # rgb = acc + T bg
            g_bg = torch.from_numpy(K.background_grad(fr.aux, v_rgb, fr.ntx).astype(np.float32))
        f = torch.from_numpy
        return f(g_xy).view(ctx.xy_shape), f(g_geom), f(g_col), g_bg, None, None


def rasterize_cpu(
    gaussians: Gaussians,
    camera: Camera,
    *,
    background: Optional[Tensor] = None,
    mode: str = "classic",
    sh_degree: Optional[int] = None,
    absgrad: bool = False,
) -> Render:
    if mode not in ("classic", "antialiased"):
        raise ValueError(f"unknown mode {mode!r}")
    g, cam = gaussians, camera
    W, H = int(cam.width), int(cam.height)
    deg = infer_sh_degree(g.colors, sh_degree)
    f32 = torch.float32
    means, quats, scales = g.means.to(f32), g.quats.to(f32), g.scales.to(f32)
    opac, colors = g.opacities.to(f32), g.colors.to(f32)
    Tcw = cam.T_cam_world.to(f32)
    N = means.shape[0]
    bg_t = None if background is None else background.to(f32).reshape(3)
    need_grad = torch.is_grad_enabled() and any(
        t.requires_grad for t in (means, quats, scales, opac, colors, Tcw) + (() if bg_t is None else (bg_t,)))

    Tn = Tcw.detach().to(torch.float64).cpu().numpy()
    Kn = cam.K.detach().to(torch.float64).cpu().numpy()
    cam_args = (np.ascontiguousarray(Tn[:3, :3]), np.ascontiguousarray(Tn[:3, 3]), float(Kn[0, 0]), float(Kn[1, 1]),
                float(Kn[0, 2]), float(Kn[1, 2]), W, H, mode == "antialiased")
    rgb_in = _f32(colors) if deg is None else np.zeros((0, 3), np.float32)  # RGB: copied by the projection
    fr = _project(_f32(means), _f32(quats), _f32(scales), _f32(opac), rgb_in, cam_args, float(cam.near),
                  float(cam.far), N)
    if deg is None:
        col_t, col_np = colors, rgb_in
    else:  # SH: evaluated in torch on the visible Gaussians
        vis_t = torch.from_numpy(fr.vis)
        with torch.set_grad_enabled(need_grad):
            col_t = gaussian_rgb(colors.index_select(0, vis_t), means.index_select(0, vis_t), Tcw, deg)
        col_np = _f32(col_t)
    _bin(fr, col_np, deg is not None)
    _composite(fr, np.zeros(3, np.float32) if bg_t is None else _f32(bg_t), need_grad)

    rows_t = torch.from_numpy(fr.rows)  # read-only views below (the API's per-Gaussian outputs)
    if need_grad:
        means2d, geom = _Project.apply(means, quats, scales, opac, Tcw, fr)
        # gsplat's [1,N,2] (DefaultStrategy reads its grad) is the view the compositing takes, so
        # both it and Render.means2d (the trainer reads that one) get the gradient, through a
        # view (a select would copy the gradient into a fresh zero tensor)
        means2d_b = means2d.unsqueeze(0)
        rgb, depth_img, alpha = _Composite.apply(means2d_b, geom, col_t, bg_t, fr, absgrad)
    else:
        means2d = rows_t[:, K.P_MX:K.P_MY + 1]
        means2d_b = means2d[None]
        rgb, depth_img, alpha = (torch.from_numpy(a) for a in (fr.rgb, fr.depth_img, fr.alpha))

    radii_t = torch.from_numpy(fr.radii)
    depths_t = rows_t[:, K.P_Z]
    return Render(
        rgb=rgb,
        depth=depth_img,
        alpha=alpha,
        means2d=means2d,
        radii=torch.from_numpy(np.maximum(fr.radii[:, 0], fr.radii[:, 1])),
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
            conics=rows_t[None, :, K.P_A:K.P_C + 1],
            opacities=rows_t[None, :, K.P_O],
            tile_size=TILE_SIZE,
            tile_width=fr.ntx,
            tile_height=fr.nty,
            n_isect=fr.n_isect,
            n_evals=fr.n_evals,  # (Gaussian, pixel) pairs visited by the forward kernel
            backend="cpu",
        ),
    )
