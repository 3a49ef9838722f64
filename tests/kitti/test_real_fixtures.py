"""The real KITTI pieces in ../shared/data, read in place."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from gsmap.geometry import invert_T, make_T, so3_exp
from gsmap.kitti import read_drive

pytestmark = pytest.mark.realdata


@pytest.fixture(scope="module")
def raw_dir(shared_data):
    p = shared_data / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_traffic_sync"
    if not p.is_dir():
        pytest.skip(f"raw traffic drive not found at {p}")
    return p


@pytest.fixture(scope="module")
def odo_dir(shared_data):
    p = shared_data / "kitti_odometry" / "sequences" / "s1"
    if not p.is_dir():
        pytest.skip(f"odometry sequence s1 not found at {p}")
    return p


@pytest.fixture(scope="module")
def raw(raw_dir):
    return read_drive(raw_dir)


def _calib(calib_file):
    """Independent plain parse of 'key: numbers' lines."""
    out = {}
    for line in calib_file.read_text().splitlines():
        k, _, rest = line.partition(":")
        try:
            out[k] = [float(x) for x in rest.split()]
        except ValueError:
            pass
    return out


def _P(calib_file, key):
    return np.array(_calib(calib_file)[key]).reshape(3, 4)


def test_raw_traffic_drive_reads_with_its_external_poses(raw, raw_dir):
    assert raw.layout == "raw" and len(raw) == 40 and (raw.width, raw.height) == (1242, 375)
    assert raw.pose_source.endswith("poses_lidar_odometry.txt")
    np.testing.assert_array_equal(raw.K, _P(raw_dir.parent / "calib_cam_to_cam.txt", "P_rect_02")[:, :3])
    assert raw.has_lidar and all(f.lidar_path is not None for f in raw.frames)
    np.testing.assert_allclose(raw.frames[0].T_world_cam, np.eye(4), atol=1e-12)
    assert 6.8 < raw.path_length() < 7.4          # README: about 7.1 m
    assert raw.frames[-1].timestamp == pytest.approx(3.9)
    assert raw.instances == [] and raw.gnss_origin is None


@pytest.mark.parametrize("i", [0, 20, 39])
def test_raw_lidar_projects_into_the_image_with_plausible_depth(raw, raw_dir, i):
    f = raw.frames[i]
    pts = raw.load_lidar(f)[:, :3]
    T_cam_lidar = invert_T(f.T_world_cam) @ f.T_world_lidar
    c = pts @ T_cam_lidar[:3, :3].T + T_cam_lidar[:3, 3]
    hfov = np.arctan2(raw.width / 2, raw.K[0, 0])
    vis = (c[:, 2] > 1.0) & (np.abs(np.arctan2(c[:, 0], c[:, 2])) < hfov)   # within the horizontal FOV
    uv = c[vis] @ raw.K.T
    uv = uv[:, :2] / uv[:, 2:]
    inside = (uv[:, 0] >= -0.5) & (uv[:, 0] < raw.width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < raw.height - 0.5)
    assert vis.sum() > 10000 and inside.mean() > 0.5
    z = c[vis][inside, 2]
    lo, med, hi = np.percentile(z, [1, 50, 99])
    assert 1.0 < lo and hi < 80.0 and 3.0 < med < 30.0
    # the same pixels as KITTI's own chain P_rect_02 R_rect_00 Tr_velo_to_cam
    c2c, v2c = _calib(raw_dir.parent / "calib_cam_to_cam.txt"), _calib(raw_dir.parent / "calib_velo_to_cam.txt")
    R_rect = make_T(np.array(c2c["R_rect_00"]).reshape(3, 3), np.zeros(3))
    Tr = make_T(np.array(v2c["R"]).reshape(3, 3), np.array(v2c["T"]))
    X = np.c_[pts[vis][:2000], np.ones(min(2000, int(vis.sum())))]
    a = (np.array(c2c["P_rect_02"]).reshape(3, 4) @ R_rect @ Tr @ X.T).T
    np.testing.assert_allclose(a[:, :2] / a[:, 2:], uv[:2000], atol=0.01)


def test_raw_poses_align_static_lidar_across_frames(raw):
    """Scans 0 and 10 (2.4 m apart), off the road corridor: our T_world_lidar brings them together,
    and 20 cm / 1 degree away from it they fit clearly worse."""
    def static(i):
        p = raw.load_lidar(i)[:, :3]
        r = np.linalg.norm(p[:, :2], axis=1)
        return p[(r > 4) & (r < 30) & (p[:, 2] > -1.2) & (np.abs(p[:, 1]) > 4)]

    a, b = static(0)[::5], static(10)
    tree = cKDTree(b)

    def median_nn(T_l10_l0):
        return float(np.median(tree.query(a @ T_l10_l0[:3, :3].T + T_l10_l0[:3, 3])[0]))

    T = invert_T(raw.frames[10].T_world_lidar) @ raw.frames[0].T_world_lidar
    ours = median_nn(T)
    assert ours < 0.15
    for d in ([0.2, 0, 0], [0, 0.2, 0], [0, 0, 0.2]):
        assert median_nn(make_T(np.eye(3), d) @ T) > ours + 0.05
    assert median_nn(make_T(so3_exp(np.array([0, 0, np.radians(1.0)])), np.zeros(3)) @ T) > ours + 0.05


def test_odometry_s1_reads(odo_dir):
    d = read_drive(odo_dir)
    assert d.layout == "odometry" and d.camera == "image_0" and d.sequence == "s1"
    assert len(d) == 51 and (d.width, d.height) == (1226, 370)
    np.testing.assert_array_equal(d.K, _P(odo_dir / "calib.txt", "P0")[:, :3])
    assert 55.0 < d.path_length() < 65.0          # README: about 60 m
    assert not d.has_lidar and d.frames[-1].timestamp == pytest.approx(5.0)
    # camera 0 poses are the file's (already re-based there)
    first = np.array((odo_dir.parent.parent / "poses" / "s1.txt").read_text().splitlines()[-1].split(), float)
    np.testing.assert_allclose(d.frames[-1].T_world_cam[:3, :4].reshape(-1), first, atol=1e-5)


def test_gsmap_info_on_both_fixtures(raw_dir, odo_dir, capsys):
    from gsmap_cli.common import run_guarded
    from gsmap_cli.main import cli

    assert run_guarded(cli, ["info", str(raw_dir), "--json", "--quiet"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["layout"] == "raw" and s["frames"] == 40 and s["image_size"] == [1242, 375]
    assert s["sensors"]["lidar"] and s["sensors"]["external_poses"] and not s["sensors"]["oxts"]
    assert s["time_span_s"] == pytest.approx(3.9) and s["path_length_m"] == pytest.approx(7.08, abs=0.1)
    assert run_guarded(cli, ["info", str(odo_dir), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "odometry" in out and "51 (000000 .. 000050)" in out and "1226x370" in out and "lidar      no" in out
