"""Dense PyTorch reference rasterizer: obviously correct, slow, small scenes only.

Every Gaussian is evaluated at every pixel ([H*W, N] tensors), so this is for tests
(a few thousand pixels times a few hundred Gaussians).  Autograd gives every gradient.
It follows the same semantics as the fast backends (gsplat's 3DGS "classic"):

* projection: EWA with the clamped perspective Jacobian, +0.3 px^2 low-pass on the
  diagonal of the 2D covariance, culled outside [near, far], opacity-aware 3-sigma
  (at most 3.33 sigma) bounding box, culled when the box misses the image;
* a Gaussian is evaluated at the pixels of every 16x16 tile its box touches, in
  per-tile depth order (stable on ties);
* alpha = min(alpha_max, o * exp(-power)), skipped if < 1/255 or power < 0; a pixel stops
  at the first Gaussian whose alpha would bring the transmittance to <= 1e-4 (that
  Gaussian is not composited).

Pixel (u, v) centres sit at integer coordinates, the convention of K.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from .sh import gaussian_rgb
from .types import (
    ALPHA_MAX,
    ALPHA_THRESHOLD,
    EPS2D,
    EXTEND_MAX,
    T_MIN,
    TILE_SIZE,
    Camera,
    Gaussians,
    Render,
    infer_sh_degree,
)


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """[N,4] (w,x,y,z) -> [N,3,3]; normalises first."""
    q = quats / quats.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    R = torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    )
    return R.reshape(-1, 3, 3)


def project_reference(g: Gaussians, cam: Camera, mode: str = "classic"):
    """Matrix-form EWA projection.  Returns dict of per-Gaussian tensors (all N)."""
    T = cam.T_cam_world
    R_cw, t_cw = T[:3, :3], T[:3, 3]
    fx, fy, cx, cy = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]
    W, H = cam.width, cam.height

    p_cam = g.means @ R_cw.T + t_cw  # [N,3]
    x, y, z = p_cam.unbind(-1)

    Rq = quat_to_rotmat(g.quats)
    S = torch.diag_embed(g.scales)
    cov_world = Rq @ S @ S @ Rq.transpose(1, 2)
    cov_cam = R_cw @ cov_world @ R_cw.T

    # clamped Jacobian (gsplat persp_proj); gsplat's principal point is ours + 0.5
    tan_fovx = 0.5 * W / fx
    tan_fovy = 0.5 * H / fy
    lim_x_pos = (W - (cx + 0.5)) / fx + 0.3 * tan_fovx
    lim_x_neg = (cx + 0.5) / fx + 0.3 * tan_fovx
    lim_y_pos = (H - (cy + 0.5)) / fy + 0.3 * tan_fovy
    lim_y_neg = (cy + 0.5) / fy + 0.3 * tan_fovy
    tx = z * torch.minimum(lim_x_pos, torch.maximum(-lim_x_neg, x / z))
    ty = z * torch.minimum(lim_y_pos, torch.maximum(-lim_y_neg, y / z))
    zeros = torch.zeros_like(z)
    J = torch.stack(
        [
            torch.stack([fx / z, zeros, -fx * tx / (z * z)], -1),
            torch.stack([zeros, fy / z, -fy * ty / (z * z)], -1),
        ],
        dim=1,
    )  # [N,2,3]
    cov2d = J @ cov_cam @ J.transpose(1, 2)
    det_orig = cov2d[:, 0, 0] * cov2d[:, 1, 1] - cov2d[:, 0, 1] * cov2d[:, 1, 0]
    cov2d = cov2d + EPS2D * torch.eye(2, dtype=cov2d.dtype, device=cov2d.device)
    det = cov2d[:, 0, 0] * cov2d[:, 1, 1] - cov2d[:, 0, 1] * cov2d[:, 1, 0]
    means2d = torch.stack([fx * x / z + cx, fy * y / z + cy], -1)

    opac = g.opacities
    if mode == "antialiased":
        comp = torch.sqrt(torch.clamp(det_orig / det, min=0.0))
        opac = opac * comp
    elif mode != "classic":
        raise ValueError(f"unknown mode {mode!r}")

    ok = (z >= cam.near) & (z <= cam.far) & (det > 0)
    safe_cov = torch.where(ok[:, None, None], cov2d, torch.eye(2, dtype=cov2d.dtype, device=cov2d.device))
    conic2 = torch.linalg.inv(safe_cov)
    conics = torch.stack([conic2[:, 0, 0], conic2[:, 0, 1], conic2[:, 1, 1]], -1)

    with torch.no_grad():
        o = opac.detach()
        ok = ok & (o >= ALPHA_THRESHOLD)
        extend = torch.clamp(torch.sqrt(2.0 * torch.log(torch.clamp(o, min=ALPHA_THRESHOLD) / ALPHA_THRESHOLD)), max=EXTEND_MAX)
        c2 = cov2d.detach()
        rx = torch.ceil(extend * torch.sqrt(torch.clamp(c2[:, 0, 0], min=0)))
        ry = torch.ceil(extend * torch.sqrt(torch.clamp(c2[:, 1, 1], min=0)))
        ok = ok & ~((rx <= 0) & (ry <= 0))
        mg = means2d.detach() + 0.5  # gsplat pixel convention
        ok = ok & ~((mg[:, 0] + rx <= 0) | (mg[:, 0] - rx >= W) | (mg[:, 1] + ry <= 0) | (mg[:, 1] - ry >= H))
        radii = torch.stack([rx, ry], -1).to(torch.int32) * ok[:, None]
    return dict(means2d=means2d, conics=conics, opacities=opac, depths=z, radii=radii, visible=ok)


def composite_reference(
    means2d: Tensor,  # [N,2]
    conics: Tensor,  # [N,3]
    colors: Tensor,  # [N,C]
    opacities: Tensor,  # [N]
    depths: Tensor,  # [N] sort key
    radii: Tensor,  # [N,2] int, 0 = culled
    width: int,
    height: int,
    alpha_max: float = ALPHA_MAX,
):
    """Dense compositing.  Returns (colors [H,W,C], alpha [H,W])."""
    dev, dt = means2d.device, means2d.dtype
    vis = (radii[:, 0] > 0) & (radii[:, 1] > 0)
    idx = torch.nonzero(vis).flatten()
    idx = idx[torch.sort(depths.detach()[idx], stable=True).indices]
    m, cn, col, op, r = means2d[idx], conics[idx], colors[idx], opacities[idx], radii[idx].to(dt)
    C = colors.shape[-1]
    if idx.numel() == 0:
        return torch.zeros(height, width, C, dtype=dt, device=dev), torch.zeros(height, width, dtype=dt, device=dev)

    # tiles touched by each Gaussian's box (gsplat isect_tiles, pixel centres at +0.5)
    with torch.no_grad():
        ntx = (width + TILE_SIZE - 1) // TILE_SIZE
        nty = (height + TILE_SIZE - 1) // TILE_SIZE
        gx = (m.detach()[:, 0] + 0.5) / TILE_SIZE
        gy = (m.detach()[:, 1] + 0.5) / TILE_SIZE
        tx0 = torch.clamp(torch.floor(gx - r[:, 0] / TILE_SIZE), 0, ntx)
        tx1 = torch.clamp(torch.ceil(gx + r[:, 0] / TILE_SIZE), 0, ntx)
        ty0 = torch.clamp(torch.floor(gy - r[:, 1] / TILE_SIZE), 0, nty)
        ty1 = torch.clamp(torch.ceil(gy + r[:, 1] / TILE_SIZE), 0, nty)

    v, u = torch.meshgrid(torch.arange(height, device=dev), torch.arange(width, device=dev), indexing="ij")
    u = u.reshape(-1)
    v = v.reshape(-1)
    tu = (u // TILE_SIZE).to(dt)[:, None]
    tv = (v // TILE_SIZE).to(dt)[:, None]
    in_tile = (tu >= tx0) & (tu < tx1) & (tv >= ty0) & (tv < ty1)  # [P,N]

    dx = m[None, :, 0] - u.to(dt)[:, None]
    dy = m[None, :, 1] - v.to(dt)[:, None]
    A, B, Cc = cn[:, 0], cn[:, 1], cn[:, 2]
    power = 0.5 * (A * dx * dx + Cc * dy * dy) + B * dx * dy
    alpha = torch.clamp(op * torch.exp(-power), max=alpha_max)
    valid = in_tile & (power >= 0) & (alpha >= ALPHA_THRESHOLD)
    alpha = torch.where(valid, alpha, torch.zeros_like(alpha))
    # stop at the first Gaussian that would bring T to <= T_MIN (exclusive)
    with torch.no_grad():
        keep = torch.cumprod(1.0 - alpha.detach(), dim=1) > T_MIN
    alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
    one_minus = 1.0 - alpha
    T_incl = torch.cumprod(one_minus, dim=1)
    T_excl = torch.cat([torch.ones_like(T_incl[:, :1]), T_incl[:, :-1]], dim=1)
    w = alpha * T_excl  # [P,N]
    out = (w @ col).reshape(height, width, C)
    a_out = (1.0 - T_incl[:, -1]).reshape(height, width)
    return out, a_out


def rasterize_reference(
    gaussians: Gaussians,
    camera: Camera,
    *,
    background: Optional[Tensor] = None,
    mode: str = "classic",
    sh_degree: Optional[int] = None,
    alpha_max: float = ALPHA_MAX,
) -> Render:
    g, cam = gaussians, camera
    deg = infer_sh_degree(g.colors, sh_degree)
    p = project_reference(g, cam, mode)
    rgb_g = gaussian_rgb(g.colors, g.means, cam.T_cam_world, deg)
    feats = torch.cat([rgb_g, p["depths"][:, None]], dim=-1)
    means2d_b = p["means2d"][None]  # [1,N,2], upstream of the compositing (retain_grad-able)
    means2d = means2d_b[0]
    out, alpha = composite_reference(
        means2d, p["conics"], feats, p["opacities"], p["depths"], p["radii"], cam.width, cam.height, alpha_max
    )
    rgb = out[..., :3]
    if background is not None:
        rgb = rgb + (1.0 - alpha)[..., None] * background.to(rgb)
    depth = torch.where(alpha > 0, out[..., 3] / torch.clamp(alpha, min=1e-10), torch.zeros_like(alpha))
    radii2 = p["radii"]
    return Render(
        rgb=rgb,
        depth=depth,
        alpha=alpha,
        means2d=means2d,
        radii=radii2.max(dim=-1).values,
        depths=p["depths"],
        info=dict(
            means2d=means2d_b,
            radii=radii2[None],
            width=cam.width,
            height=cam.height,
            n_cameras=1,
            gaussian_ids=None,
            depths=p["depths"][None],
            conics=p["conics"][None],
            opacities=p["opacities"][None],
            tile_size=TILE_SIZE,
        ),
    )
