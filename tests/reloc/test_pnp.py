"""PnP adapter: accuracy under noise and outliers, failure cases, the half-pixel convention."""
from __future__ import annotations

import numpy as np
import pytest

from gsmap.errors import InputError
from gsmap.geometry import invert_T, make_T, pose_error, so3_exp
from gsmap.reloc.pnp import estimate_pose_pnp, reprojection_errors

K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])
W, H = 1242, 375


def _scene(n, rng, *, noise_px=0.0, outlier_frac=0.0):
    T_cam_world = make_T(so3_exp(rng.normal(size=3) * 0.2), rng.normal(size=3) * 2.0)
    # sample pixels and depths, back-project to world so every point is visible
    uv = np.stack([rng.uniform(0, W - 1, n), rng.uniform(0, H - 1, n)], 1)
    z = rng.uniform(4.0, 30.0, n)
    pc = np.concatenate([(uv - K[:2, 2]) / [K[0, 0], K[1, 1]] * z[:, None], z[:, None]], 1)
    pw = pc @ invert_T(T_cam_world)[:3, :3].T + invert_T(T_cam_world)[:3, 3]
    obs = uv + rng.normal(size=uv.shape) * noise_px
    n_out = int(outlier_frac * n)
    out = rng.choice(n, n_out, replace=False)
    obs[out] = np.stack([rng.uniform(0, W - 1, n_out), rng.uniform(0, H - 1, n_out)], 1)
    is_out = np.zeros(n, bool)
    is_out[out] = True
    return T_cam_world, obs, pw, is_out


def test_noise_and_half_outliers_recover_pose():
    rng = np.random.default_rng(1)
    T_gt, p2, p3, is_out = _scene(1000, rng, noise_px=0.3, outlier_frac=0.5)
    res = estimate_pose_pnp(p2, p3, K, W, H, max_error_px=3.0)
    assert res.success, res.reason
    dt, dr = pose_error(invert_T(res.T_cam_world), invert_T(T_gt))
    assert dt < 1e-3 and np.degrees(dr) < 0.01, (dt, np.degrees(dr))
    # the inliers are the true correspondences (outliers landing within 3 px by chance are rare)
    assert (res.inlier_mask & is_out).sum() <= 5
    assert (res.inlier_mask[~is_out]).mean() > 0.99
    assert res.covariance.shape == (6, 6) and np.all(np.isfinite(res.covariance))
    assert 0.1 < res.reproj_rmse_px < 0.6


def test_exact_data_has_no_half_pixel_bias():
    rng = np.random.default_rng(2)
    T_gt, p2, p3, _ = _scene(300, rng)
    res = estimate_pose_pnp(p2, p3, K, W, H)
    assert res.success, res.reason
    dt, dr = pose_error(invert_T(res.T_cam_world), invert_T(T_gt))
    assert dt < 1e-6 and dr < 1e-8, (dt, dr)
    assert np.max(reprojection_errors(res.T_cam_world, p2, p3, K)) < 1e-5


def test_shifting_only_the_keypoints_would_bias():
    # the convention matters: a half-pixel shift of the 2D points alone moves the pose measurably
    rng = np.random.default_rng(3)
    T_gt, p2, p3, _ = _scene(300, rng)
    res = estimate_pose_pnp(p2 + 0.5, p3, K, W, H)
    _, dr = pose_error(invert_T(res.T_cam_world), invert_T(T_gt))
    assert np.degrees(dr) > 0.02


def test_too_few_points_fail_with_reason():
    rng = np.random.default_rng(4)
    _, p2, p3, _ = _scene(8, rng)
    res = estimate_pose_pnp(p2, p3, K, W, H, min_inliers=12)
    assert not res.success and "too few" in res.reason
    assert res.inlier_mask.shape == (8,) and res.num_inliers == 0


def test_all_outliers_fail():
    rng = np.random.default_rng(5)
    _, p2, p3, _ = _scene(200, rng)
    p2 = rng.permutation(p2)          # no true correspondences left
    res = estimate_pose_pnp(p2, p3, K, W, H, max_error_px=2.0, min_inliers=30)
    assert not res.success


@pytest.mark.parametrize("jitter_m", [0.0, 1e-3, 1e-2])
def test_collinear_points_fail_instead_of_wrong_pose(jitter_m):
    # pycolmap returns poses metres off for nearly collinear points; they must come back as failures
    rng = np.random.default_rng(6)
    T_cam_world = make_T(so3_exp([0.0, 0.1, 0.0]), [0.2, 0.1, 0.0])
    s = rng.uniform(0, 1, 100)
    p3 = np.array([-3.0, 1.0, 8.0]) + s[:, None] * np.array([6.0, 0.5, 12.0])    # one 3D line
    p3 = p3 + rng.normal(size=p3.shape) * jitter_m
    pc = p3 @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    p2 = pc[:, :2] / pc[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2] + rng.normal(size=(100, 2)) * 0.5 * (jitter_m > 0)
    res = estimate_pose_pnp(p2, p3, K, W, H)
    assert not res.success
    assert res.reason is not None


def test_nonfinite_rows_are_outliers():
    rng = np.random.default_rng(7)
    T_gt, p2, p3, _ = _scene(100, rng)
    p3[:10] = np.nan
    res = estimate_pose_pnp(p2, p3, K, W, H)
    assert res.success and not res.inlier_mask[:10].any() and res.num_inliers == 90


def test_prior_pose_is_used():
    rng = np.random.default_rng(8)
    T_gt, p2, p3, _ = _scene(200, rng, noise_px=0.2, outlier_frac=0.3)
    T0 = T_gt.copy()
    T0[:3, 3] += 0.01
    res = estimate_pose_pnp(p2, p3, K, W, H, init_T_cam_world=T0)
    assert res.success
    dt, _ = pose_error(invert_T(res.T_cam_world), invert_T(T_gt))
    assert dt < 2e-3


def test_bad_shapes_raise_input_error():
    with pytest.raises(InputError):
        estimate_pose_pnp(np.zeros((5, 3)), np.zeros((5, 3)), K, W, H)
    with pytest.raises(InputError):
        estimate_pose_pnp(np.zeros((5, 2)), np.zeros((4, 3)), K, W, H)
