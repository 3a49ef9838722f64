"""CUDA backend: the one adapter around gsplat (imported lazily).

gsplat puts pixel centres at +0.5 while our K puts them at integers, so the principal
point is shifted by +0.5 on the way in and the 2D means by -0.5 on the way out.
Note: gsplat 1.5.x clamps alpha at 0.999 where the cpu/reference backends use 0.99, so
they differ where opacity * exp(-power) > 0.99.  For densification use
``render.info["means2d"]`` (gsplat's own tensor; its ``.grad`` / ``.absgrad`` are filled);
``render.means2d`` is a shifted copy.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from .types import EPS2D, TILE_SIZE, Camera, Gaussians, Render, infer_sh_degree


def rasterize_cuda(
    gaussians: Gaussians,
    camera: Camera,
    *,
    background: Optional[Tensor] = None,
    mode: str = "classic",
    sh_degree: Optional[int] = None,
    absgrad: bool = False,
) -> Render:
    if not torch.cuda.is_available():
        raise RuntimeError("backend 'cuda' needs a CUDA GPU (torch.cuda.is_available() is False)")
    from gsplat import rasterization  # lazy: importing gsplat may JIT-compile its extension

    g, cam = gaussians, camera
    dev = torch.device("cuda") if not g.means.is_cuda else g.means.device
    deg = infer_sh_degree(g.colors, sh_degree)
    f32 = torch.float32
    Kp = cam.K.to(dev, f32).clone()
    Kp[0, 2] += 0.5
    Kp[1, 2] += 0.5
    T = cam.T_cam_world.to(dev, f32)
    bg = None if background is None else background.to(dev, f32).reshape(1, 3)
    out, alphas, meta = rasterization(
        means=g.means.to(dev, f32),
        quats=g.quats.to(dev, f32),
        scales=g.scales.to(dev, f32),
        opacities=g.opacities.to(dev, f32),
        colors=g.colors.to(dev, f32),
        viewmats=T[None],
        Ks=Kp[None],
        width=int(cam.width),
        height=int(cam.height),
        near_plane=float(cam.near),
        far_plane=float(cam.far),
        eps2d=EPS2D,
        sh_degree=deg,
        backgrounds=bg,
        render_mode="RGB+ED",
        rasterize_mode=mode,
        packed=False,
        absgrad=absgrad,
        tile_size=TILE_SIZE,
    )
    rgb = out[0, ..., :3]
    alpha = alphas[0, ..., 0]
    depth = torch.where(alpha > 0, out[0, ..., 3], torch.zeros_like(alpha))
    radii2 = meta["radii"]
    if radii2.dim() == 2:  # older gsplat: [C, N]
        radii2 = radii2[..., None].expand(*radii2.shape, 2)
    info = dict(meta)
    info.update(n_cameras=1, width=int(cam.width), height=int(cam.height), backend="cuda")
    return Render(
        rgb=rgb,
        depth=depth,
        alpha=alpha,
        means2d=meta["means2d"][0] - 0.5,
        radii=radii2[0].max(dim=-1).values,
        depths=meta["depths"][0],
        info=info,
    )
