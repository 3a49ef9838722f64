"""Round trips of the KITTI readers on tiny hand-made folders with known ground truth."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from gsmap.errors import InputError
from gsmap.geometry import invert_T, make_T, so3_exp
from gsmap.kitti import detect_layout, read_drive
from gsmap.kitti.poses import format_kitti_poses, format_tum_poses

import kitti_writer as kw


def _max_err(frames, expected):
    return max(float(np.abs(f.T_world_cam - e).max()) for f, e in zip(frames, expected))


def test_raw_oxts_poses_calib_and_timestamps(tmp_path):
    t = kw.make_raw_drive(tmp_path, n=5)
    d = read_drive(t.drive)
    assert d.layout == "raw" and len(d) == 5 and d.camera == "image_02" and d.pose_source == "oxts"
    assert (d.width, d.height) == (kw.W, kw.H)
    np.testing.assert_allclose(d.K, kw.P_RECT[2][:, :3])
    assert _max_err(d.frames, t.T_world_cam2) < 1e-6          # oxts -> Mercator -> camera 2 chain
    np.testing.assert_allclose(d.frames[0].T_world_cam, np.eye(4), atol=1e-12)
    np.testing.assert_allclose([f.timestamp for f in d.frames], 0.1 * np.arange(5), atol=1e-9)
    assert d.gnss_origin == pytest.approx((kw.LAT0, kw.LON0, kw.ALT0), abs=1e-9)
    # LiDAR pose = camera pose @ T_cam_velo; projecting with it equals projecting with P_rect_02 R_rect Tr
    f = d.frames[3]
    np.testing.assert_allclose(f.T_world_lidar, f.T_world_cam @ kw.T_cam_velo(2), atol=1e-9)
    X = np.c_[d.load_lidar(f)[:, :3], np.ones(200)]
    P_chain = kw.P_RECT[2] @ kw.T_rect4(kw.R_RECT_00) @ make_T(kw.R_VELO_CAM, kw.T_VELO_CAM)
    a = (P_chain @ X.T).T
    b = (d.K @ (invert_T(f.T_world_cam) @ f.T_world_lidar @ X.T)[:3]).T
    np.testing.assert_allclose(a[:, :2] / a[:, 2:], b[:, :2] / b[:, 2:], atol=1e-4)  # px
    assert d.instances and d.gt_dir is None


def test_raw_tracklets_box_centre_in_world(tmp_path):
    t = kw.make_raw_drive(tmp_path, n=5)
    d = read_drive(t.drive)
    by_label = {i.label: i for i in d.instances}
    car, ped = by_label["Car"], by_label["Pedestrian"]
    assert car.frames == [1, 2, 3, 4] and car.size == pytest.approx(t.car_lwh)
    for T in car.T_world_obj.values():   # a parked car stays put in the world, as a box centre
        np.testing.assert_allclose(T, t.T_world_car, atol=1e-5)
    assert ped.frames == [0, 1] and ped.size == pytest.approx((0.8, 0.6, 1.7))
    # pedestrian at frame 0: bottom centre (8, 3, -1.6) in Velodyne, lifted by h/2 along Velodyne z
    c_velo = invert_T(kw.T_cam_velo(2)) @ ped.T_world_obj[0] @ np.array([0, 0, 0, 1.0])
    np.testing.assert_allclose(c_velo[:3], [8.0, 3.0, -1.6 + 0.85], atol=1e-6)


def test_raw_frame_slice_rebases_world_and_instances(tmp_path):
    t = kw.make_raw_drive(tmp_path, n=5)
    d = read_drive(t.drive, frames=slice(1, 4))
    assert [f.name for f in d.frames] == ["0000000001", "0000000002", "0000000003"]
    assert [f.index for f in d.frames] == [0, 1, 2]
    expected = invert_T(t.T_world_cam2[1])[None] @ t.T_world_cam2[1:4]
    assert _max_err(d.frames, expected) < 1e-6
    assert d.frames[0].timestamp == 0.0
    car = next(i for i in d.instances if i.label == "Car")
    assert car.frames == [0, 1, 2]
    np.testing.assert_allclose(car.T_world_obj[2], invert_T(t.T_world_cam2[1]) @ t.T_world_car, atol=1e-5)
    ped = next(i for i in d.instances if i.label == "Pedestrian")
    assert ped.frames == [0]          # its frame 0 lies outside the slice
    with pytest.raises(InputError, match="select no frame"):
        read_drive(t.drive, frames=slice(10, 12))


@pytest.mark.parametrize("fmt", ["kitti", "tum"])
def test_raw_external_trajectory_replaces_oxts(tmp_path, fmt):
    t = kw.make_raw_drive(tmp_path, n=5)
    # the file gives rectified camera 0 in some other world: G moves everything
    G = make_T(so3_exp(np.array([0.2, -0.5, 0.1])), [100.0, -20.0, 3.0])
    T_world_cam0 = G[None] @ t.T_world_cam2 @ kw.T_camx_rect0(2)[None]
    p = tmp_path / f"traj.{fmt}.txt"
    p.write_text(format_kitti_poses(T_world_cam0) if fmt == "kitti"
                 else "# t tx ty tz qx qy qz qw\n" + format_tum_poses(0.1 * np.arange(5), T_world_cam0))
    d = read_drive(t.drive, poses=p)
    assert d.pose_source == str(p)
    assert _max_err(d.frames, t.T_world_cam2) < 1e-6
    assert d.gnss_origin is not None      # oxts is still there for the GNSS reference
    d2 = read_drive(t.drive, poses=p, poses_format=fmt)
    assert _max_err(d2.frames, t.T_world_cam2) < 1e-6


def test_raw_without_oxts_uses_poses_file_in_drive(tmp_path):
    t = kw.make_raw_drive(tmp_path, n=4, oxts=False)
    with pytest.raises(InputError, match="no poses"):
        read_drive(t.drive)
    T_world_cam0 = t.T_world_cam2 @ kw.T_camx_rect0(2)[None]
    (t.drive / "poses_lidar_odometry.txt").write_text(format_kitti_poses(T_world_cam0))
    d = read_drive(t.drive)
    assert d.pose_source.endswith("poses_lidar_odometry.txt") and d.gnss_origin is None
    assert _max_err(d.frames, t.T_world_cam2) < 1e-6


def test_raw_masks_gt_and_other_camera(tmp_path):
    t = kw.make_raw_drive(tmp_path, n=3)
    kw.write_png(t.drive / "sky_mask_02" / "data" / "0000000001.png")
    kw.write_png(t.drive / "dynamic_mask_02" / "data" / "0000000002.png")
    (t.drive / "gt").mkdir()
    d = read_drive(t.drive)
    assert [f.sky_mask_path is not None for f in d.frames] == [False, True, False]
    assert d.frames[2].dynamic_mask_path == t.drive / "dynamic_mask_02" / "data" / "0000000002.png"
    assert d.gt_dir == t.drive / "gt"
    for i in range(3):
        kw.write_png(t.drive / "image_03" / "data" / f"{i:010d}.png")
    d3 = read_drive(t.drive, camera="image_03")
    np.testing.assert_allclose(d3.K, kw.P_RECT[3][:, :3])
    # camera 3 sits at the baseline from camera 2: same rig motion, conjugated
    T_c3_c2 = kw.T_camx_rect0(3) @ invert_T(kw.T_camx_rect0(2))
    exp3 = [T_c3_c2 @ T @ invert_T(T_c3_c2) for T in t.T_world_cam2]
    assert _max_err(d3.frames, exp3) < 1e-6


def test_layout_detection_day_folder_and_drive_choice(tmp_path):
    t = kw.make_raw_drive(tmp_path, n=3)
    day = t.drive.parent
    assert detect_layout(day) == ("raw", t.drive, None)
    assert len(read_drive(day)) == 3
    shutil.copytree(t.drive, day / "2011_09_26_drive_0002_sync")
    with pytest.raises(InputError, match="holds 2"):
        read_drive(day)
    assert read_drive(day, seq="0002").root.name == "2011_09_26_drive_0002_sync"
    assert read_drive(day, seq="1").root.name == "2011_09_26_drive_0001_sync"


def test_odometry_colour_grayscale_lidar_times(tmp_path):
    seq_dir, T0 = kw.make_odometry(tmp_path, n=6, lidar=True)
    d = read_drive(seq_dir)
    assert d.layout == "odometry" and d.camera == "image_2" and d.sequence == "07" and len(d) == 6
    np.testing.assert_allclose(d.K, kw.P_RECT[2][:, :3])
    T2 = T0 @ invert_T(kw.T_camx_rect0(2))[None]
    assert _max_err(d.frames, invert_T(T2[0])[None] @ T2) < 1e-9
    np.testing.assert_allclose([f.timestamp for f in d.frames], 0.103 * np.arange(6), atol=1e-9)
    f = d.frames[2]
    T_cam0_velo = kw.T_rect4(kw.R_RECT_00) @ make_T(kw.R_VELO_CAM, kw.T_VELO_CAM)
    np.testing.assert_allclose(invert_T(f.T_world_cam) @ f.T_world_lidar, kw.T_camx_rect0(2) @ T_cam0_velo,
                               atol=1e-9)
    g = read_drive(seq_dir, camera="image_00")
    assert g.camera == "image_0" and _max_err(g.frames, T0) < 1e-9
    # odometry root + seq is the same drive
    assert read_drive(tmp_path, seq="07").root == d.root


def test_odometry_falls_back_to_grayscale_and_steps_without_times(tmp_path):
    seq_dir, T0 = kw.make_odometry(tmp_path, n=4, cam_dirs=(0,), times=False)
    d = read_drive(seq_dir)
    assert d.camera == "image_0" and not d.has_lidar
    np.testing.assert_allclose([f.timestamp for f in d.frames], [0, 0.1, 0.2, 0.3], atol=1e-12)
    with pytest.raises(InputError, match="image_3"):
        read_drive(seq_dir, camera="image_03")


def test_tracking_oxts_labels_and_selection(tmp_path):
    root, E, T_world_car, (h, w, l) = kw.make_tracking(tmp_path / "tracking", n=5)
    for path, seq in ((root, None), (root, "3"), (root / "image_02" / "0003", None)):
        d = read_drive(path, seq=seq)
        assert d.layout == "tracking" and d.sequence == "0003" and len(d) == 5
    assert _max_err(d.frames, E) < 1e-6
    np.testing.assert_allclose(d.K, kw.P_RECT[2][:, :3])
    assert d.has_lidar and d.gnss_origin == pytest.approx((kw.LAT0, kw.LON0, kw.ALT0))
    assert len(d.instances) == 1        # DontCare ignored
    car = d.instances[0]
    assert car.label == "Car" and car.id == 0 and car.size == pytest.approx((l, w, h))
    assert car.frames == [0, 1, 2, 3, 4]
    np.testing.assert_allclose(car.T_world_obj[0], T_world_car, atol=1e-5)   # frame 0: rect0 axes = world
    for T in car.T_world_obj.values():
        np.testing.assert_allclose(T[:3, 3], T_world_car[:3, 3], atol=1e-5)   # centre, not bottom
        # label_02 keeps only the heading (ry): the ego pitch/roll tilt it by well under a degree
        assert np.degrees(np.arccos(np.clip(T[:3, 0] @ T_world_car[:3, 0], -1, 1))) < 1.0
    with pytest.raises(InputError, match="sequence '9' not found"):
        read_drive(root, seq="9")


def test_tracking_camera_from_path_and_cli_frames(tmp_path, capsys):
    import json

    from gsmap_cli.common import run_guarded
    from gsmap_cli.main import cli

    root, *_ = kw.make_tracking(tmp_path / "trk", n=4)
    for i in range(4):
        kw.write_png(root / "image_03" / "0003" / f"{i:06d}.png")
    d = read_drive(root / "image_03" / "0003")
    assert d.camera == "image_03"
    np.testing.assert_allclose(d.K, kw.P_RECT[3][:, :3])
    assert run_guarded(cli, ["info", str(root), "--frames", "1:4:2", "--json", "--quiet"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames"] == 2 and (s["first_frame"], s["last_frame"]) == ("000001", "000003")
    assert run_guarded(cli, ["info", str(root), "--frames", "1:x", "--quiet"]) == 2
