"""Renderer properties: edge-adaptive anti-aliasing gives the full 2x2 picture,
solid textures are view-consistent, the LiDAR pattern is HDL-64E-like."""
from __future__ import annotations

import numpy as np

from gsmap.geometry import invert_T
from gsmap.synth import calib as C
from gsmap.synth.layout import make_layout
from gsmap.synth.render import ActorScene, Caster, actor_mesh, lidar_directions, render_camera


def _setup(cfg, scale=0.3):
    lay = make_layout(cfg)
    cal = C.kitti_calib(scale)
    caster = Caster(lay)
    acts = ActorScene.of(actor_mesh(lay, list(enumerate(lay.actors)), 1.0))
    T = lay.T_G_imu(1.0) @ invert_T(cal.T_cam2_imu)
    return caster, acts, T, cal


def test_adaptive_aa_matches_full_supersampling(tiny_cfg):
    caster, acts, T, cal = _setup(tiny_cfg)
    full = render_camera(caster, acts, T, cal.K, cal.width, cal.height, 2, True, adaptive=False)
    fast = render_camera(caster, acts, T, cal.K, cal.width, cal.height, 2, True, adaptive=True)
    assert np.array_equal(full.depth, fast.depth) and np.array_equal(full.instance, fast.instance)
    psnr = 10 * np.log10(1.0 / np.mean((full.rgb - fast.rgb) ** 2))
    assert psnr > 35.0, psnr
    one = render_camera(caster, acts, T, cal.K, cal.width, cal.height, 1, True)
    # supersampling does change edges: the test above is not vacuous
    assert np.mean((full.rgb - one.rgb) ** 2) > 4 * np.mean((full.rgb - fast.rgb) ** 2)


def test_texture_is_view_consistent(tiny_cfg):
    """A static surface point has the same colour seen from two poses (Lambert,
    solid texture): compare the pixel of a road point in two frames."""
    caster, acts, T0, cal = _setup(tiny_cfg, scale=0.5)
    T1 = T0.copy()
    T1[:3, 3] += T0[:3, :3] @ np.array([0.3, 0.0, 0.8])      # 30 cm right, 80 cm ahead
    r0 = render_camera(caster, acts, T0, cal.K, cal.width, cal.height)
    r1 = render_camera(caster, acts, T1, cal.K, cal.width, cal.height)
    K = cal.K
    v, u = np.mgrid[int(cal.height * 0.75):cal.height - 2:3, 20:cal.width - 20:7]
    z = r0.depth[v, u]
    ok = np.isfinite(z) & (r0.instance[v, u] < 0)
    p_cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)[ok]
    p_w = p_cam @ T0[:3, :3].T + T0[:3, 3]
    q = (p_w - T1[:3, 3]) @ T1[:3, :3]
    uv = q @ K.T
    uv = np.round(uv[:, :2] / uv[:, 2:]).astype(int)
    inside = (uv[:, 0] >= 1) & (uv[:, 0] < cal.width - 1) & (uv[:, 1] >= 1) & (uv[:, 1] < cal.height - 1)
    c0 = r0.rgb[v[ok], u[ok]][inside]
    c1 = r1.rgb[uv[inside, 1], uv[inside, 0]]
    same_depth = np.abs(r1.depth[uv[inside, 1], uv[inside, 0]] - q[inside, 2]) < 0.05
    err = np.abs(c0 - c1).max(1)[same_depth]
    assert len(err) > 100
    assert np.median(err) < 0.04, np.median(err)


def test_lidar_pattern():
    d = lidar_directions(64, 500)
    assert d.shape == (64 * 500, 3) and np.allclose(np.linalg.norm(d, axis=1), 1)
    el = np.degrees(np.arcsin(d[:, 2]))
    assert np.isclose(el.max(), 2.0) and np.isclose(el.min(), -24.8)
    assert len(np.unique(np.round(el, 6))) == 64
