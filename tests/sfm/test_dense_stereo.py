"""Plane-sweep stereo (gsmap.sfm.mvs): measured depth of a textured plane, neighbour
choice, the two-view consistency test and the points handed to a LiDAR-free build."""
from types import SimpleNamespace

import numpy as np

from gsmap.sfm.mvs import DenseStereoConfig, _consistent, dense_stereo_points, pick_neighbours, sweep_depth

W, H = 160, 96
K = np.array([[120.0, 0, (W - 1) / 2], [0, 120.0, (H - 1) / 2], [0, 0, 1]])


def _texture(X, Y):
    rng = np.random.default_rng(3)
    out = np.zeros_like(X)
    for _ in range(12):
        f = rng.uniform(2, 9, 2)
        out += np.sin(f[0] * X + f[1] * Y + rng.uniform(0, 6.3))
    return (0.5 + out / 12).astype(np.float32)


def _view_of_plane(centre, depth=10.0):
    """Grey image [H,W] of the textured plane z = depth seen from a camera at `centre`
    looking along +z (no rotation), and its T_world_cam."""
    v, u = np.indices((H, W)).astype(np.float64)
    dx, dy = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    s = depth - centre[2]
    img = _texture(centre[0] + dx * s, centre[1] + dy * s)
    T = np.eye(4)
    T[:3, 3] = centre
    return img, T


def test_sweep_measures_the_depth_of_a_textured_plane_to_one_percent():
    ref, T0 = _view_of_plane(np.zeros(3))
    left, T1 = _view_of_plane(np.array([-0.8, 0.0, 0.0]))
    right, T2 = _view_of_plane(np.array([0.8, 0.0, 0.3]))
    cfg = DenseStereoConfig(min_depth_m=2.0, max_depth_m=60.0, n_depths=160)
    depth, ncc = sweep_depth(ref, K, T0, [(left, T1), (right, T2)], cfg)
    measured = depth > 0
    assert measured.mean() > 0.4                     # most of the view is textured and seen twice
    rel = np.abs(depth[measured] - 10.0) / 10.0
    assert np.median(rel) < 0.01 and np.percentile(rel, 95) < 0.03
    assert ncc[measured].min() >= cfg.min_ncc


def test_a_textureless_view_gives_no_depth():
    flat = np.full((H, W), 0.4, np.float32)
    T1 = np.eye(4)
    T1[0, 3] = 0.8
    depth, _ = sweep_depth(flat, K, np.eye(4), [(flat, T1)], DenseStereoConfig())
    assert not (depth > 0).any()


def test_neighbours_are_the_nearest_frames_within_the_distance_and_angle_window():
    Ts = []
    for x in (0.0, 0.1, 1.0, 2.0, 20.0):
        T = np.eye(4)
        T[0, 3] = x
        Ts.append(T)
    turned = np.eye(4)
    turned[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]   # optical axis 90 deg away
    turned[0, 3] = 0.5
    Ts.append(turned)
    assert pick_neighbours(Ts, 0, 2) == [2, 3]            # 0.1 m: too little parallax; 20 m, turned: out


def test_consistency_keeps_agreeing_depths_and_drops_the_others():
    d0 = np.full((H, W), 10.0, np.float32)
    T1 = np.eye(4)
    T1[0, 3] = 0.5
    ok = _consistent(d0, K, np.eye(4), np.full((H, W), 10.0, np.float32), T1, 0.01)
    bad = _consistent(d0, K, np.eye(4), np.full((H, W), 11.0, np.float32), T1, 0.01)
    assert ok.mean() > 0.8 and not bad.any()


def test_points_lie_on_the_plane_and_leave_out_the_boxes_of_dynamic_instances():
    frames, images = {}, {}
    for i, x in enumerate((-0.8, 0.0, 0.8)):
        img, T = _view_of_plane(np.array([x, 0.0, 0.0]))
        frames[i] = SimpleNamespace(T_world_cam=T, dynamic_mask_path=None)
        images[i] = np.repeat(img[..., None], 3, 2)
    drive = SimpleNamespace(frames=frames, K=K, width=W, height=H)
    cfg = DenseStereoConfig(min_depth_m=2.0, max_depth_m=60.0, n_depths=160, voxel_m=0.05)
    xyz, rgb, stats = dense_stereo_points(drive, [0, 1, 2], images, cfg)
    assert stats["points"] == len(xyz) > 500 and rgb.shape == xyz.shape
    assert np.median(np.abs(xyz[:, 2] - 10.0)) < 0.1
    T_obj_world = np.eye(4)                              # a box over the left half of the plane
    T_obj_world[:3, 3] = [4.0, 0.0, -10.0]
    xyz_b, _, _ = dense_stereo_points(drive, [0, 1, 2], images, cfg,
                                      boxes={0: [(T_obj_world, np.array([4.0, 5.0, 1.0]))]}, box_margin=0.0)
    assert len(xyz_b) < len(xyz) and not ((xyz_b[:, 0] < -0.1) & (np.abs(xyz_b[:, 2] - 10) < 1)).any()
