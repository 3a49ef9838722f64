"""2D->3D lifting: planes (dense and LiDAR-sparse), step edges, invalid depth."""
from __future__ import annotations

import numpy as np
import pytest

from gsmap.errors import InputError
from gsmap.geometry import make_T, so3_exp, transform_points
from gsmap.reloc.lifting import lift_keypoints, lookup_depth

K = np.array([[200.0, 0.0, 79.5], [0.0, 200.0, 59.5], [0.0, 0.0, 1.0]])
W, H = 160, 120


def _plane_depth(n_cam, d):
    """z-depth [H,W] of the plane n.X = d (camera frame), pixel centres at integers."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    return d / (rays @ n_cam)


def _plane_point(kp, n_cam, d):
    rays = np.stack([(kp[:, 0] - K[0, 2]) / K[0, 0], (kp[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(kp))], -1)
    return rays * (d / (rays @ n_cam))[:, None]


def test_dense_slanted_plane_subpixel():
    n = np.array([0.0, -0.3, 1.0])
    n /= np.linalg.norm(n)
    depth = _plane_depth(n, 8.0).astype(np.float32)
    rng = np.random.default_rng(0)
    kp = np.stack([rng.uniform(2, W - 3, 200), rng.uniform(2, H - 3, 200)], 1)
    T = make_T(so3_exp([0.1, -0.2, 0.05]), [1.0, 2.0, -3.0])
    pw, valid = lift_keypoints(kp, depth, K, T)
    assert valid.all()
    gt = transform_points(T, _plane_point(kp, n, 8.0))
    err = np.linalg.norm(pw - gt, axis=1)
    assert err.max() < 2e-3, err.max()     # bilinear in depth on a plane: sub-mm to mm at 8 m


def test_sparse_rows_like_lidar_still_lift():
    n = np.array([0.0, -0.2, 1.0])
    n /= np.linalg.norm(n)
    dense = _plane_depth(n, 10.0)
    sparse = np.full_like(dense, np.inf)
    sparse[::3, ::2] = dense[::3, ::2]          # scan lines every 3 rows, every 2nd column
    rng = np.random.default_rng(1)
    kp = np.stack([rng.uniform(4, W - 5, 300), rng.uniform(4, H - 5, 300)], 1)
    z_exact, v_exact = lookup_depth(kp, sparse, window_px=0)
    z, valid = lookup_depth(kp, sparse, window_px=3)
    assert v_exact.mean() < 0.3 and valid.mean() > 0.98
    gt = _plane_point(kp, n, 10.0)[:, 2]
    rel = np.abs(z[valid] - gt[valid]) / gt[valid]
    assert np.median(rel) < 0.005 and rel.max() < 0.02


def test_step_edge_takes_near_surface_and_rejects_far_side():
    depth = np.full((H, W), 20.0, np.float32)
    depth[:, :80] = 5.0                          # foreground occupies columns 0..79
    kp = np.array([[78.6, 60.0],                 # inside foreground next to the edge
                   [80.6, 60.0],                 # background, 1 px from the edge: ambiguous
                   [120.0, 60.0],                # background far from the edge
                   [40.0, 60.0]])
    z, valid = lookup_depth(kp, depth, window_px=3)
    assert valid.tolist() == [True, False, True, True]
    assert z[0] == pytest.approx(5.0) and z[2] == pytest.approx(20.0) and z[3] == pytest.approx(5.0)
    # never a mixed value across the edge
    assert not np.any((z[valid] > 5.5) & (z[valid] < 19.0))


def test_invalid_depth_values_are_rejected():
    depth = np.full((H, W), np.inf, np.float32)
    depth[10:20, 10:20] = 0.0
    depth[30:40, 30:40] = np.nan
    depth[50:60, 50:60] = -1.0
    depth[100, 150] = 7.0
    kp = np.array([[15.0, 15.0], [35.0, 35.0], [55.0, 55.0], [80.0, 80.0], [151.0, 101.0], [-50.0, 5.0], [np.nan, 3.0]])
    pw, valid = lift_keypoints(kp, depth, K, np.eye(4))
    assert valid.tolist() == [False, False, False, False, True, False, False]
    assert np.isnan(pw[~valid]).all()
    assert pw[4, 2] == pytest.approx(7.0)


def test_bad_shapes():
    with pytest.raises(InputError):
        lift_keypoints(np.zeros((3, 2)), np.zeros((4, 4, 1)), K, np.eye(4))
    with pytest.raises(InputError):
        lift_keypoints(np.zeros((3, 2)), np.zeros((4, 4)), np.eye(4), np.eye(4))
