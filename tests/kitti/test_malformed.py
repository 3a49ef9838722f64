"""Malformed drives: `gsmap info BAD` exits 2 with one line naming the file and the problem."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gsmap_cli.common import run_guarded
from gsmap_cli.main import cli

import kitti_writer as kw


def _info(path: Path, capsys, *extra: str) -> tuple[int, str]:
    capsys.readouterr()
    rc = run_guarded(cli, ["info", str(path), "--quiet", *extra])
    err = capsys.readouterr().err.strip()
    return rc, err


def _assert_one_line_error(rc: int, err: str, names: str, *words: str) -> None:
    assert rc == 2, err
    assert len(err.splitlines()) == 1, err
    assert err.startswith("error: ") and "Traceback" not in err
    assert names in err, err
    for w in words:
        assert w in err, err


def _replace_line(path: Path, key: str, new: str | None) -> None:
    lines = [ln for ln in path.read_text().splitlines()]
    out = [(new if ln.startswith(key) else ln) for ln in lines]
    path.write_text("\n".join(x for x in out if x is not None) + "\n")


@pytest.fixture
def raw(tmp_path):
    return kw.make_raw_drive(tmp_path, n=4).drive


def test_truncated_velodyne_scan(raw, capsys):
    p = raw / "velodyne_points" / "data" / "0000000002.bin"
    p.write_bytes(p.read_bytes()[:-6])
    _assert_one_line_error(*_info(raw, capsys), "0000000002.bin", "truncated Velodyne scan")


def test_oxts_line_with_29_values(raw, capsys):
    p = raw / "oxts" / "data" / "0000000001.txt"
    p.write_text(" ".join(p.read_text().split()[:29]) + "\n")
    _assert_one_line_error(*_info(raw, capsys), "0000000001.txt", "expected 30 values, got 29")


@pytest.mark.parametrize("key,file", [("P_rect_02", "calib_cam_to_cam.txt"), ("R_rect_00", "calib_cam_to_cam.txt"),
                                      ("T:", "calib_velo_to_cam.txt"), ("R:", "calib_imu_to_velo.txt")])
def test_missing_calib_key(raw, capsys, key, file):
    _replace_line(raw.parent / file, key, None)
    _assert_one_line_error(*_info(raw, capsys), file, "missing calibration key", repr(key.rstrip(":")))


@pytest.mark.parametrize("bad", ["nan", "inf", "-Infinity", "1.0.0", "0x1p3", "1e999"])
def test_non_finite_or_unparsable_calib_value(raw, capsys, bad):
    p = raw.parent / "calib_velo_to_cam.txt"
    vals = " ".join(f"{x:.6e}" for x in kw.T_VELO_CAM[:2])
    _replace_line(p, "T:", f"T: {vals} {bad}")
    rc, err = _info(raw, capsys)
    _assert_one_line_error(rc, err, "calib_velo_to_cam.txt", "'T'", "value 3")


def test_calib_that_is_binary_garbage(raw, capsys):
    (raw.parent / "calib_cam_to_cam.txt").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe garbage")
    _assert_one_line_error(*_info(raw, capsys), "calib_cam_to_cam.txt", "binary data")


def test_nan_in_external_pose(tmp_path, capsys):
    t = kw.make_raw_drive(tmp_path, n=4, oxts=False)
    rows = [" ".join(["1", "0", "0", str(i), "0", "1", "0", "0", "0", "0", "1", "0"]) for i in range(4)]
    rows[2] = rows[2].replace(" 2 ", " nan ", 1)
    (t.drive / "poses_lidar_odometry.txt").write_text("\n".join(rows) + "\n")
    _assert_one_line_error(*_info(t.drive, capsys), "poses_lidar_odometry.txt", "line 3", "non-finite")


def test_wrong_column_count_in_poses(raw, capsys, tmp_path):
    p = tmp_path / "poses.txt"
    p.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 3 + "1 0 0 0 0 1 0 0 0 0 1\n")
    _assert_one_line_error(*_info(raw, capsys, "--poses", str(p), "--poses-format", "kitti"), "poses.txt",
                           "line 4: expected 12 values, got 11")


def test_pose_count_differs_from_frames(raw, capsys, tmp_path):
    p = tmp_path / "poses.txt"
    p.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 3)
    _assert_one_line_error(*_info(raw, capsys, "--poses", str(p)), "poses.txt", "3 poses, 4 frames")


def test_pose_that_is_not_a_rotation(raw, capsys, tmp_path):
    p = tmp_path / "poses.txt"
    p.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 3 + "2 0 0 0 0 1 0 0 0 0 1 0\n")
    _assert_one_line_error(*_info(raw, capsys, "--poses", str(p)), "poses.txt", "row 4", "not a rotation")


def test_gap_in_frame_numbering(raw, capsys):
    (raw / "image_02" / "data" / "0000000002.png").unlink()
    _assert_one_line_error(*_info(raw, capsys), "image_02/data", "missing frame 0000000002")


def test_scan_without_image_counts_differ(raw, capsys):
    (raw / "image_02" / "data" / "0000000003.png").unlink()
    _assert_one_line_error(*_info(raw, capsys), "data", "counts differ", "3 images, 4 OXTS")


def test_image_and_scan_counts_differ(raw, capsys):
    (raw / "velodyne_points" / "data" / "0000000003.bin").unlink()
    _assert_one_line_error(*_info(raw, capsys), "velodyne_points/data", "image and scan counts differ",
                           "4 images, 3 scan")


def test_frame_whose_image_is_corrupt(raw, capsys):
    (raw / "image_02" / "data" / "0000000001.png").write_bytes(b"not a png")
    _assert_one_line_error(*_info(raw, capsys), "0000000001.png", "not a readable image")


def test_malformed_tracklet_xml(raw, capsys):
    p = raw / "tracklet_labels.xml"
    p.write_text(p.read_text()[:700])
    _assert_one_line_error(*_info(raw, capsys), "tracklet_labels.xml", "malformed XML")


def test_tracklet_count_mismatch(raw, capsys):
    p = raw / "tracklet_labels.xml"
    p.write_text(p.read_text().replace("<count>2</count>", "<count>3</count>", 1))
    _assert_one_line_error(*_info(raw, capsys), "tracklet_labels.xml", "<count> says 3 but there are 2")


def test_empty_folders(tmp_path, capsys):
    empty = tmp_path / "nothing"
    empty.mkdir()
    _assert_one_line_error(*_info(empty, capsys), "nothing", "empty folder")
    t = kw.make_raw_drive(tmp_path / "x", n=2)
    for p in (t.drive / "image_02" / "data").iterdir():
        p.unlink()
    _assert_one_line_error(*_info(t.drive, capsys), "image_02/data", "no images")


def test_missing_path_and_unknown_layout(tmp_path, capsys):
    _assert_one_line_error(*_info(tmp_path / "nope", capsys), "nope", "no such file or folder")
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "a.txt").write_text("x")
    _assert_one_line_error(*_info(tmp_path / "junk", capsys), "junk", "cannot tell the KITTI layout")


def test_label_02_wrong_columns_and_bad_numbers(tmp_path, capsys):
    root, *_ = kw.make_tracking(tmp_path / "trk", n=3)
    p = root / "label_02" / "0003.txt"
    good = p.read_text()
    p.write_text(good + "2 5 Car 0 0 0 1 2 3 4 1.5 1.6 4.0 1 2\n")
    _assert_one_line_error(*_info(root, capsys), "0003.txt", "line 7: expected 17 columns, got 15")
    p.write_text(good.replace(" 1.5 1.7 4.0 ", " 1.5 abc 4.0 ", 1))
    _assert_one_line_error(*_info(root, capsys), "0003.txt", "line 1", "not a number: 'abc'")


def test_tracking_missing_calib_key_and_oxts_count(tmp_path, capsys):
    root, *_ = kw.make_tracking(tmp_path / "trk", n=3)
    c = root / "calib" / "0003.txt"
    good = c.read_text()
    _replace_line(c, "Tr_velo_cam", None)
    _assert_one_line_error(*_info(root, capsys), "0003.txt", "missing calibration key 'Tr_velo_cam' or 'Tr_velo_to_cam'")
    c.write_text(good)
    o = root / "oxts" / "0003.txt"
    o.write_text("\n".join(o.read_text().splitlines()[:2]) + "\n")
    _assert_one_line_error(*_info(root, capsys), "oxts/0003.txt", "2 lines, 3 images")


def test_odometry_missing_poses_and_times_mismatch(tmp_path, capsys):
    seq_dir, _ = kw.make_odometry(tmp_path, n=3)
    (seq_dir / "times.txt").write_text("0\n0.1\n")
    _assert_one_line_error(*_info(seq_dir, capsys), "times.txt", "2 times, 3 images")
    (tmp_path / "poses" / "07.txt").unlink()
    _assert_one_line_error(*_info(seq_dir, capsys), "poses/07.txt", "no poses")


def test_verbose_still_exits_2(raw, capsys):
    (raw / "oxts" / "data" / "0000000000.txt").write_text("1 2 3\n")
    capsys.readouterr()
    assert run_guarded(cli, ["info", str(raw), "-v"]) == 2
    assert "expected 30 values, got 3" in capsys.readouterr().err


def test_latitude_out_of_range(raw, capsys):
    p = raw / "oxts" / "data" / "0000000001.txt"
    vals = p.read_text().split()
    vals[0] = "91.0"
    p.write_text(" ".join(vals) + "\n")
    _assert_one_line_error(*_info(raw, capsys), "0000000001.txt", "latitude 91")


def test_subprocess_exit_code(raw):
    import subprocess
    import sys

    (raw / "velodyne_points" / "data" / "0000000000.bin").write_bytes(np.zeros(5, np.float32).tobytes()[:18])
    gsmap = Path(sys.executable).parent / "gsmap"
    if not gsmap.exists():
        pytest.skip("gsmap console script not installed in this environment")
    r = subprocess.run([str(gsmap), "info", str(raw), "--quiet"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "0000000000.bin" in r.stderr and "truncated" in r.stderr


def test_unreadable_image_folder(raw, capsys):
    import os

    if os.geteuid() == 0:
        pytest.skip("root reads any folder")
    d = raw / "image_02" / "data"
    d.chmod(0o000)
    try:
        _assert_one_line_error(*_info(raw, capsys), "image_02/data", "cannot")
    finally:
        d.chmod(0o755)
