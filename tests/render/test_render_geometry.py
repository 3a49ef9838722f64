"""Renders of scenes with known geometry."""

import math

import torch

from gsmap.render import Camera, Gaussians, rasterize, render_rgbd
from gsmap.render.scenes import kitti_camera


def plane_gaussians(points, normal_axis, spacing, opacity=0.9):
    n = points.shape[0]
    scales = torch.full((n, 3), 0.7 * spacing)
    scales[:, normal_axis] = 1e-3
    quats = torch.zeros(n, 4)
    quats[:, 0] = 1.0
    return Gaussians(points, quats, scales, torch.full((n,), opacity), torch.rand(n, 3))


def test_fronto_parallel_plane_depth():
    cam = kitti_camera(160, 48)
    z0, s = 12.0, 0.1
    xs = torch.arange(-14.0, 14.0, s)
    ys = torch.arange(-5.0, 5.0, s)
    X, Y = torch.meshgrid(xs, ys, indexing="ij")
    pts = torch.stack([X.flatten(), Y.flatten(), torch.full((X.numel(),), z0)], -1)
    r = render_rgbd(plane_gaussians(pts, 2, s), cam, backend="cpu")
    assert (r.alpha > 0.99).all()
    torch.testing.assert_close(r.depth, torch.full_like(r.depth, z0), atol=2e-5, rtol=0)


def test_ground_plane_depth():
    """Road plane 1.65 m below the camera: depth at row v is fy * h / (v - cy)."""
    W, H = 248, 75
    cam = kitti_camera(W, H)
    h, s = 1.65, 0.08
    xs = torch.arange(-12.0, 12.0, s)
    zs = torch.arange(3.0, 40.0, s)
    X, Z = torch.meshgrid(xs, zs, indexing="ij")
    pts = torch.stack([X.flatten(), torch.full((X.numel(),), h), Z.flatten()], -1)
    g = plane_gaussians(pts, 1, s, opacity=0.95)
    r = render_rgbd(g, cam, backend="cpu")
    fy, cy = cam.K[1, 1].item(), cam.K[1, 2].item()
    v = torch.arange(H, dtype=torch.float32)
    z_true = fy * h / (v - cy)
    rows = (v - cy > 0) & (z_true > 4.0) & (z_true < 25.0)
    dz_dv = z_true**2 / (fy * h)  # depth extent of one pixel row on the plane
    assert rows.sum() > 10
    cols = slice(W // 4, 3 * W // 4)
    assert (r.alpha[rows][:, cols] > 0.99).all()
    # expected depth of splats on the plane: within 1.5 pixel rows' depth extent of the
    # ray/plane intersection (front splats occlude, biasing it slightly nearer)
    err = (r.depth[rows][:, cols] - z_true[rows, None]).abs() / dz_dv[rows, None]
    assert err.max() < 1.5, err.max()
    near = rows & (z_true < 12.0)
    rel = (r.depth[near][:, cols] - z_true[near, None]).abs() / z_true[near, None]
    assert rel.max() < 0.06, rel.max()


def test_single_gaussian_is_centred_on_integer_pixel():
    """K has pixel centres at integers: a Gaussian projecting to (u, v) peaks at pixel (u, v)."""
    K = torch.tensor([[50.0, 0, 20.0], [0, 50.0, 15.0], [0, 0, 1]])
    cam = Camera(K, torch.eye(4), 41, 31)
    g = Gaussians(torch.tensor([[0.0, 0.0, 5.0]]), torch.tensor([[1.0, 0, 0, 0]]), torch.full((1, 3), 0.05),
                  torch.tensor([0.8]), torch.ones(1, 3))
    for be in ("cpu", "reference"):
        r = render_rgbd(g, cam, backend=be)
        v, u = divmod(int(r.alpha.argmax()), 41)
        assert (u, v) == (20, 15)
        # symmetric about the centre pixel
        torch.testing.assert_close(r.alpha[15, 19], r.alpha[15, 21])
        torch.testing.assert_close(r.alpha[14, 20], r.alpha[16, 20])
        assert math.isclose(r.alpha[15, 20].item(), 0.8 * 1.0, rel_tol=0.2)
        assert r.means2d[0].tolist() == [20.0, 15.0]
