"""Triangulation with known poses on exact synthetic correspondences."""
from __future__ import annotations

import numpy as np

from gsmap.geometry import invert_T, make_T, so3_exp
from gsmap.sfm.config import TriangulateConfig
from gsmap.sfm.multiview import (fundamental_from_poses, max_ray_angle, project, refine_points,
                                 sampson_distance, triangulate_dlt)
from gsmap.sfm.triangulate import filter_tracks

K = np.array([[300.0, 0, 160.0], [0, 300.0, 60.0], [0, 0, 1]])
W, H = 320, 120


def _cameras(n=5, step=1.0):
    """Cameras driving along +z (OpenCV: z forward), slightly yawed: T_cam_world [n,4,4]."""
    T = [make_T(so3_exp(np.array([0.0, 0.02 * i, 0.0])), np.array([0.1 * np.sin(i), 0.0, step * i]))
         for i in range(n)]
    return np.array([invert_T(t) for t in T])


def _scene(rng, n=200):
    return np.column_stack([rng.uniform(-8, 8, n), rng.uniform(-2, 2, n), rng.uniform(8, 30, n)])


def _observe(X, T_cam_world):
    pts, ims = np.meshgrid(np.arange(len(X)), np.arange(len(T_cam_world)), indexing="ij")
    pts, ims = pts.ravel(), ims.ravel()
    uv, z = project(X, pts, ims, K, T_cam_world)
    return pts, ims, uv


def test_dlt_recovers_exact_points_to_a_millimetre():
    rng = np.random.default_rng(0)
    X = _scene(rng)
    T = _cameras()
    pts, ims, uv = _observe(X, T)
    # tracks of varying length: drop some observations (keep >= 2 per point)
    keep = rng.uniform(size=len(pts)) < 0.7
    keep[np.unique(pts, return_index=True)[1]] = True
    keep[np.unique(pts, return_index=True)[1] + 1] = True
    Xe = triangulate_dlt(pts[keep], ims[keep], uv[keep], len(X), K, T)
    assert np.max(np.linalg.norm(Xe - X, axis=1)) < 1e-3


def test_refinement_converges_from_a_perturbed_start():
    rng = np.random.default_rng(1)
    X = _scene(rng)
    T = _cameras()
    pts, ims, uv = _observe(X, T)
    X0 = X + rng.normal(0, 0.3, X.shape)
    X1 = refine_points(X0, pts, ims, uv, K, T, iters=10)
    assert np.median(np.linalg.norm(X1 - X, axis=1)) < 1e-3
    assert np.max(np.linalg.norm(X1 - X, axis=1)) < 1e-2


def test_refinement_lowers_the_reprojection_error_under_pixel_noise():
    rng = np.random.default_rng(1)
    X = _scene(rng)
    T = _cameras()
    pts, ims, uv = _observe(X, T)
    noisy = uv + rng.normal(0, 0.5, uv.shape)
    X0 = triangulate_dlt(pts, ims, noisy, len(X), K, T)
    X1 = refine_points(X0, pts, ims, noisy, K, T, iters=5)

    def sq(Xe):
        e = project(Xe, pts, ims, K, T)[0] - noisy
        c = np.zeros(len(X))
        np.add.at(c, pts, np.sum(e ** 2, axis=1))
        return c

    assert np.all(sq(X1) <= sq(X0) + 1e-9)        # never worse, per point
    assert sq(X1).sum() < 0.99 * sq(X0).sum()


def test_filtering_drops_bad_observations_and_bad_tracks():
    rng = np.random.default_rng(2)
    X = _scene(rng, 100)
    T = _cameras()
    pts, ims, uv = _observe(X, T)
    uv = uv.copy()
    # point 0..9: one observation 15 px off (an outlier the filter must remove, keeping the point)
    for p in range(10):
        uv[(pts == p) & (ims == 2)] += 15.0
    # points 10..19: every observation scrambled (a wrong track: must be dropped entirely)
    for p in range(10, 20):
        s = pts == p
        uv[s] = rng.uniform([0, 0], [W, H], size=(s.sum(), 2))
    X0 = triangulate_dlt(pts, ims, uv, len(X), K, T)
    cfg = TriangulateConfig(max_reproj_px=2.0, min_tri_angle_deg=0.5)
    Xf, o_pt, o_im, keep, stats = filter_tracks(X0, pts, ims, uv, K, T, cfg)
    kept_points = np.unique(pts[keep])
    assert set(range(10)) <= set(kept_points.tolist())            # outlier observation removed, point kept
    assert not any((pts[keep] == p).any() and (ims[keep][pts[keep] == p] == 2).any() for p in range(10))
    assert not set(range(10, 20)) & set(kept_points.tolist())      # scrambled tracks gone
    assert len(Xf) == len(kept_points) == o_pt.max() + 1
    good = np.isin(np.arange(len(X)), kept_points)
    # the surviving points are where they should be (re-indexed in order)
    assert np.max(np.linalg.norm(Xf - X[good], axis=1)) < 1e-3


def test_small_triangulation_angle_is_filtered():
    T = _cameras(2, step=0.05)                      # 5 cm baseline
    X = np.array([[3.0, 0.0, 10.0], [0.2, 0.1, 200.0]])
    pts, ims, uv = _observe(X, T)
    ang = max_ray_angle(X, pts, ims, T)
    assert np.degrees(ang[1]) < 0.1
    cfg = TriangulateConfig(min_tri_angle_deg=1.0, max_depth_m=1000.0)
    Xf, *_ = filter_tracks(triangulate_dlt(pts, ims, uv, 2, K, T), pts, ims, uv, K, T, cfg)
    assert np.degrees(ang[0]) < 1.0
    assert len(Xf) == 0                                  # both below 1 degree at 5 cm
    T = _cameras(2, step=1.0)
    pts, ims, uv = _observe(X[:1], T)
    assert np.degrees(max_ray_angle(X[:1], pts, ims, T)[0]) > 1.0
    Xf, *_ = filter_tracks(triangulate_dlt(pts, ims, uv, 1, K, T), pts, ims, uv, K, T, cfg)
    assert len(Xf) == 1 and np.allclose(Xf[0], X[0], atol=1e-4)


def test_sampson_distance_of_the_known_poses():
    rng = np.random.default_rng(3)
    X = _scene(rng, 50)
    T = _cameras(2)
    _, _, uv = _observe(X, T)
    uv = uv.reshape(len(X), 2, 2)
    F = fundamental_from_poses(K, T[0], T[1])
    assert np.max(sampson_distance(F, uv[:, 0], uv[:, 1])) < 1e-6
    shifted = uv[:, 1] + np.array([0.0, 5.0])        # off the (mostly horizontal-ish) epipolar lines
    assert np.median(sampson_distance(F, uv[:, 0], shifted)) > 0.5
