"""render_static_rgbd on a tiny map: depth against the known geometry, sky, cache."""
import numpy as np
import pytest

from gsmap.anchors.render import render_static_rgbd, _cache, clear_cache
from gsmap.geometry import invert_T, make_T
from gsmap.io.map_store import load_map

from anchor_fixtures import H, K, W


def test_depth_matches_geometry_and_sky_fills_the_rest(tiny_map):
    m = load_map(tiny_map)
    T_world_cam = make_T(np.eye(3), [0.0, 0.0, 5.0])
    rgb, depth, alpha = render_static_rgbd(m, K, invert_T(T_world_cam), W, H, backend="cpu")
    assert rgb.shape == (H, W, 3) and depth.shape == (H, W) and alpha.shape == (H, W)
    assert rgb.dtype == depth.dtype == alpha.dtype == np.float32
    assert 0 <= rgb.min() and rgb.max() <= 1
    # road pixels (bottom rows, centre columns): plane y = 1.5 -> z = 1.5 * fy / (v - cy)
    v = np.arange(H)
    rows = v[v > 50]
    z_true = 1.5 * K[1, 1] / (rows - K[1, 2])
    z = depth[rows, W // 2]
    ok = np.isfinite(z)
    assert ok.mean() > 0.9
    assert np.median(np.abs(z[ok] - z_true[ok]) / z_true[ok]) < 0.05
    # the top centre looks down the corridor past its walls (end at 40 m, top at -3 m): sky
    assert not np.isfinite(depth[0, W // 2])
    assert alpha[0, W // 2] < 0.5
    assert rgb[0, W // 2, 2] > 0.8  # sky blue from the cube map
    assert np.isfinite(depth[alpha >= 0.5]).all() and not np.isfinite(depth[alpha < 0.5]).any()


def test_cached_and_repeatable(tiny_map):
    clear_cache()
    m = load_map(tiny_map)
    T = invert_T(make_T(np.eye(3), [0.5, 0.0, 3.0]))
    a = render_static_rgbd(m, K, T, W, H, backend="cpu")
    assert len(_cache) == 1
    b = render_static_rgbd(m, K, T, W, H, backend="cpu")
    assert len(_cache) == 1
    for x, y in zip(a, b):
        assert np.array_equal(x, y)


def test_dynamic_nodes_only_with_dynamic(tmp_path):
    from anchor_fixtures import add_rigid_car, make_map

    m = load_map(add_rigid_car(make_map(tmp_path / "MAP")))
    T = invert_T(make_T(np.eye(3), [0.0, 0.0, 3.0]))
    _, d_static, _ = render_static_rgbd(m, K, T, W, H, backend="cpu")
    rgb, d_dyn, _ = render_static_rgbd(m, K, T, W, H, backend="cpu", with_dynamic_frame=3)
    # frame 3: the block sits at z = 11, 8 m in front of this camera; the static render sees past it
    c = (H // 2 + 4, W // 2)
    assert d_dyn[c] == pytest.approx(8.0, abs=0.3)
    assert not np.isfinite(d_static[c]) or d_static[c] > 12.0
    assert rgb[c].min() > 0.9
    _, d_dyn5, _ = render_static_rgbd(m, K, T, W, H, backend="cpu", with_dynamic_frame=5)
    assert d_dyn5[c] == pytest.approx(10.0, abs=0.3)


def test_frustum_cull_and_partial_sky_change_nothing(tiny_map):
    """The fast path (cull + sky only where visible) equals a plain render with the full sky."""
    import torch

    from gsmap.anchors import render as R
    from gsmap.render import Camera, render_rgbd

    m = load_map(tiny_map)
    for T_world_cam in (make_T(np.eye(3), [0.0, 0.0, 5.0]), make_T(np.eye(3), [2.0, -1.0, 20.0])):
        T = invert_T(T_world_cam)
        rgb, depth, alpha = render_static_rgbd(m, K, T, W, H, backend="cpu")
        scene = R._scene_tensors(m, None, torch.device("cpu"))
        assert len(R.visible_subset(scene["gaussians"], K, T, W, H)) < len(scene["gaussians"])
        cam = Camera(torch.tensor(K, dtype=torch.float32), torch.tensor(T, dtype=torch.float32), W, H)
        full = render_rgbd(scene["gaussians"], cam, backend="cpu")
        sky = R.sky_colours(scene["cubemap"], K, T, W, H)
        from gsmap.scene.sky import pixel_directions, sample_cubemap

        R_wc = torch.tensor(T_world_cam[:3, :3], dtype=torch.float32)
        trainer_sky = sample_cubemap(scene["cubemap"], pixel_directions(torch.tensor(K), R_wc, W, H)).reshape(H, W, 3)
        assert torch.allclose(sky, trainer_sky.clamp(0, 1), atol=1e-5)
        ref_rgb = (full.rgb + (1 - full.alpha)[..., None] * sky).clamp(0, 1).numpy()
        assert np.allclose(rgb, ref_rgb, atol=R.SKY_SKIP + 1e-5)
        assert np.allclose(alpha, full.alpha.numpy(), atol=1e-5)
        ok = np.isfinite(depth)
        assert np.allclose(depth[ok], full.depth.numpy()[ok], rtol=1e-4)
