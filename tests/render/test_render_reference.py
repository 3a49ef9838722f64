"""The dense reference itself: autograd gradients against finite differences (float64)."""

import pytest
import torch

from gsmap.render import Camera, Gaussians, rasterize
from gsmap.render.scenes import random_pose


def tiny_scene(seed, n=6, W=18, H=12, sh=False):
    g = torch.Generator().manual_seed(seed)
    d = torch.float64
    f = 18.0
    zz = 3.0 + 3.0 * torch.rand(n, generator=g, dtype=d)
    uu = torch.rand(n, generator=g, dtype=d) * W
    vv = torch.rand(n, generator=g, dtype=d) * H
    K = torch.tensor([[f, 0, W / 2 - 0.3], [0, f, H / 2 + 0.1], [0, 0, 1]], dtype=d)
    p = torch.stack([(uu - K[0, 2]) / f * zz, (vv - K[1, 2]) / f * zz, zz], -1)
    T = random_pose(seed, rot_deg=4.0, trans=0.1).to(d)
    Ti = torch.linalg.inv(T)
    means = p @ Ti[:3, :3].T + Ti[:3, 3]
    quats = torch.randn(n, 4, generator=g, dtype=d)
    scales = 0.15 + 0.25 * torch.rand(n, 3, generator=g, dtype=d)
    opac = 0.2 + 0.6 * torch.rand(n, generator=g, dtype=d)  # < 0.99: no clamp kink
    colors = 0.3 * torch.randn(n, 4, 3, generator=g, dtype=d) if sh else torch.rand(n, 3, generator=g, dtype=d)
    return [means, quats, scales, opac, colors, T], K, W, H


@pytest.mark.parametrize("seed,sh,mode", [(0, False, "classic"), (1, True, "antialiased")])
def test_reference_gradcheck(seed, sh, mode):
    xs, K, W, H = tiny_scene(seed, sh=sh)
    xs = [x.clone().requires_grad_() for x in xs]
    bg = torch.tensor([0.3, 0.2, 0.1], dtype=torch.float64)

    def f(means, quats, scales, opac, colors, T):
        r = rasterize(Gaussians(means, quats, scales, opac, colors), Camera(K, T, W, H), backend="reference",
                      background=bg, mode=mode)
        return r.rgb, r.depth, r.alpha

    r = f(*xs)
    assert r[2].max() > 0.3
    assert torch.autograd.gradcheck(f, xs, eps=1e-6, atol=1e-5, rtol=1e-3, fast_mode=True)


def test_reference_gradcheck_full_jacobian_small():
    """Full (slow-mode) Jacobian check on an even smaller problem."""
    xs, K, W, H = tiny_scene(2, n=3, W=10, H=8)
    xs = [x.clone().requires_grad_() for x in xs]

    def f(means, quats, scales, opac, colors, T):
        r = rasterize(Gaussians(means, quats, scales, opac, colors), Camera(K, T, W, H), backend="reference")
        return r.rgb, r.depth, r.alpha

    assert f(*xs)[2].max() > 0.3
    assert torch.autograd.gradcheck(f, xs, eps=1e-6, atol=1e-5, rtol=1e-3)
