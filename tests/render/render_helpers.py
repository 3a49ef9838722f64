"""Helpers shared by the renderer tests."""

import numpy as np
import torch

from gsmap.render import Camera, Gaussians


def clone_inputs(g: Gaussians, cam: Camera, dtype=None, requires_grad=True):
    """Fresh leaf copies of every differentiable input."""
    def leaf(t):
        t = t.detach().clone()
        if dtype is not None:
            t = t.to(dtype)
        return t.requires_grad_(requires_grad)

    gs = Gaussians(*(leaf(t) for t in (g.means, g.quats, g.scales, g.opacities, g.colors)))
    c = Camera(K=cam.K.detach().clone().to(dtype or cam.K.dtype), T_cam_world=leaf(cam.T_cam_world),
               width=cam.width, height=cam.height, near=cam.near, far=cam.far)
    return gs, c


def leaves(gs: Gaussians, cam: Camera):
    return {"means": gs.means, "quats": gs.quats, "scales": gs.scales, "opacities": gs.opacities,
            "colors": gs.colors, "T_cam_world": cam.T_cam_world}


def loss_weights(H, W, seed=123):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(H, W, 3, generator=g), torch.rand(H, W, generator=g), torch.rand(H, W, generator=g) - 0.5)


def scalar_loss(r, w):
    w_rgb, w_d, w_a = w
    return (r.rgb * w_rgb).sum() + 0.1 * (r.depth * w_d).sum() + (r.alpha * w_a).sum()


def assert_grad_close(a: torch.Tensor, b: torch.Tensor, name: str, rel: float = 1e-3):
    """Gradient a matches reference b to a relative 1e-3: normwise, and elementwise against
    the tensor's own scale."""
    a, b = a.detach().double(), b.detach().double()
    scale = b.abs().max().item()
    assert np.isfinite(a.numpy()).all(), f"{name}: non-finite gradient"
    if scale == 0:
        assert a.abs().max().item() == 0, f"{name}: reference grad is 0 but got {a.abs().max().item()}"
        return
    err = (a - b).abs().max().item()
    nrel = ((a - b).norm() / b.norm()).item()
    assert err <= rel * scale and nrel <= rel, f"{name}: max err {err:.3e} (scale {scale:.3e}), normwise rel {nrel:.3e}"

