"""Pieces of the relocalization loop that need no map: failure measures, K scaling,
pose deltas, the eval statistics."""
import numpy as np
import pytest

from gsmap.geometry import invert_T, make_T, so3_exp
from gsmap.reloc.evaluate import list_queries, read_kitti_poses, summarize_errors
from gsmap.reloc.locate import (camera_centre_std, inlier_spread, keypoint_uniformity, pose_delta,
                                scaled_intrinsics)
from gsmap.errors import InputError


def test_uniformity_uniform_vs_clustered():
    rng = np.random.default_rng(0)
    uniform = np.stack(np.meshgrid(np.arange(8) * 100 + 50, np.arange(8) * 50 + 25), -1).reshape(-1, 2)
    assert keypoint_uniformity(uniform.astype(float), 800, 400) == pytest.approx(1.0)
    clustered = rng.uniform(0, 50, size=(64, 2))
    assert keypoint_uniformity(clustered, 800, 400) == 0.0
    assert keypoint_uniformity(np.zeros((0, 2)), 800, 400) == 0.0


def test_spread_is_hull_area_fraction():
    pts = np.array([[0, 0], [100, 0], [100, 50], [0, 50], [50, 25]], float)
    assert inlier_spread(pts, 200, 100) == pytest.approx(0.25)
    assert inlier_spread(pts[:2], 200, 100) == 0.0


def test_scaled_intrinsics_keeps_pixel_centres():
    K = np.array([[700.0, 0, 600.5], [0, 700.0, 180.0], [0, 0, 1]])
    K2 = scaled_intrinsics(K, (1242, 375), (621, 187.5))
    # a point projecting to the centre of pixel u in the big image lands on (u+0.5)/2-0.5
    X = np.array([1.0, 0.5, 10.0])
    u1 = K @ X / X[2]
    u2 = K2 @ X / X[2]
    assert u2[0] == pytest.approx((u1[0] + 0.5) * 0.5 - 0.5)
    assert u2[1] == pytest.approx((u1[1] + 0.5) * 0.5 - 0.5)


def test_pose_delta_in_centre_and_degrees():
    Ta = make_T(so3_exp([0, 0.01, 0]), [1, 2, 3])
    Tb = invert_T(invert_T(Ta) @ make_T(np.eye(3), [0.02, 0, 0]))
    dt, dr = pose_delta(Ta, Tb)
    assert dt == pytest.approx(0.02) and dr == pytest.approx(0.0, abs=1e-9)


def test_camera_centre_std_pure_translation_noise():
    T = make_T(so3_exp([0.1, 0.2, 0.3]), [1.0, -2.0, 5.0])
    cov = np.zeros((6, 6))
    cov[3:, 3:] = np.eye(3) * 0.04 ** 2
    assert camera_centre_std(T, cov) == pytest.approx(0.04)
    assert camera_centre_std(T, None) is None


def _rows():
    return [
        {"status": "localized", "t_err_m": 0.01, "r_err_deg": 0.05, "time_s": 1.0, "iterations": 2,
         "timings_ms": {"render": 10.0}},
        {"status": "localized", "t_err_m": 0.03, "r_err_deg": 0.2, "time_s": 2.0, "iterations": 4,
         "timings_ms": {"render": 30.0}},
        {"status": "localized", "t_err_m": 0.9, "r_err_deg": 3.0, "time_s": 3.0, "iterations": 3,
         "timings_ms": {"render": 20.0}},
        {"status": "failed", "time_s": 0.5, "iterations": 0, "timings_ms": {}},
    ]


def test_summary_statistics_and_recall():
    s = summarize_errors(_rows())
    assert s["queries"] == 4 and s["failed"] == 1 and s["failed_frac"] == 0.25
    assert s["median_t_cm"] == pytest.approx(3.0)
    assert s["mean_t_cm"] == pytest.approx((1 + 3 + 90) / 3)
    assert s["recall_1cm_1deg"] == 0.25          # failures count as infinite error
    assert s["recall_5cm_0p5deg"] == 0.5
    assert s["recall_50cm_5deg"] == 0.5
    assert s["false_positives"] == 1 and s["false_positive_frac"] == 0.25
    assert s["median_iters"] == 3.0
    assert s["stage_ms"]["render"] == pytest.approx(15.0)


def test_queries_folder_validation(tmp_path):
    with pytest.raises(InputError, match="no poses.txt"):
        list_queries(tmp_path)
    (tmp_path / "a.png").write_bytes(b"x")
    (tmp_path / "poses.txt").write_text(" ".join(["1"] * 12) + "\n" + " ".join(["1"] * 12) + "\n")
    with pytest.raises(InputError, match="1 images but 2 poses"):
        list_queries(tmp_path)
    (tmp_path / "poses.txt").write_text("1 2 3\n")
    with pytest.raises(InputError, match="line 1: expected 12"):
        read_kitti_poses(tmp_path / "poses.txt")
    (tmp_path / "poses.txt").write_text(" ".join(["nan"] * 12) + "\n")
    with pytest.raises(InputError, match="finite"):
        read_kitti_poses(tmp_path / "poses.txt")
