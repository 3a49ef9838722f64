"""Backend dispatch: one signature for every backend."""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from .types import Camera, Gaussians, Render

BACKENDS = ("cpu", "cuda", "reference")


def available_backends() -> list:
    """Backends usable in this process ("cuda" only with a GPU and gsplat)."""
    out = ["cpu", "reference"]
    if torch.cuda.is_available():
        try:
            import gsplat  # noqa: F401

            out.insert(0, "cuda")
        except Exception:  # pragma: no cover - depends on the machine
            pass
    return out


def _resolve(backend: str, gaussians: Gaussians) -> str:
    if backend == "auto":
        return "cuda" if (torch.cuda.is_available() and gaussians.means.is_cuda) else "cpu"
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose from auto, {', '.join(BACKENDS)}")
    return backend


def rasterize(
    gaussians: Gaussians,
    camera: Camera,
    *,
    backend: str = "auto",
    background: Optional[Tensor] = None,
    mode: str = "classic",
    sh_degree: Optional[int] = None,
    absgrad: bool = False,
) -> Render:
    """Render RGB, expected z-depth and alpha of ``gaussians`` seen by ``camera``.

    backend: "auto" (cuda when a GPU is there and the tensors live on it, else cpu),
             "cpu" (numba), "cuda" (gsplat), "reference" (dense torch, tests only).
    background: [3] colour composited as rgb + (1 - alpha) * background.
    mode: "classic" (3DGS) or "antialiased" (gsplat's opacity compensation).
    sh_degree: SH degree to evaluate when colours are SH [N,K,3] (default: all of K).
    absgrad: also give info["means2d"] an ``absgrad`` [1,N,2] in the backward, the sums of
             |dL/dmeans2d| over pixels (gsplat's, for DefaultStrategy(absgrad=True));
             cpu and cuda backends.
    Differentiable w.r.t. every Gaussian tensor and camera.T_cam_world.
    """
    b = _resolve(backend, gaussians)
    if b == "cpu":
        from .cpu import rasterize_cpu

        return rasterize_cpu(gaussians, camera, background=background, mode=mode, sh_degree=sh_degree,
                             absgrad=absgrad)
    if b == "reference":
        from .reference import rasterize_reference

        return rasterize_reference(gaussians, camera, background=background, mode=mode, sh_degree=sh_degree)
    from .cuda import rasterize_cuda

    return rasterize_cuda(gaussians, camera, background=background, mode=mode, sh_degree=sh_degree,
                          absgrad=absgrad)


@torch.no_grad()
def render_rgbd(gaussians: Gaussians, camera: Camera, *, backend: str = "auto", background: Optional[Tensor] = None,
                mode: str = "classic", sh_degree: Optional[int] = None) -> Render:
    """Forward-only render (no autograd graph): the fast path for anchors and relocalization."""
    return rasterize(gaussians, camera, backend=backend, background=background, mode=mode, sh_degree=sh_degree)
