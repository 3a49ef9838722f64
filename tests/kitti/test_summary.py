"""`summarize_drive` and `gsmap info` (drive text, --json, map dispatch)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from gsmap.kitti import read_drive
from gsmap.kitti.summary import format_summary, summarize_drive
from gsmap_cli.common import run_guarded
from gsmap_cli.main import cli

import kitti_writer as kw


def test_summary_of_a_raw_drive(tmp_path):
    t = kw.make_raw_drive(tmp_path, n=5)
    kw.write_png(t.drive / "sky_mask_02" / "data" / "0000000000.png")
    (t.drive / "gt").mkdir()
    s = summarize_drive(read_drive(t.drive))
    assert s["layout"] == "raw" and s["frames"] == 5 and s["image_size"] == [kw.W, kw.H]
    assert s["time_span_s"] == pytest.approx(0.4)
    expected_len = np.linalg.norm(np.diff(t.T_world_cam2[:, :3, 3], axis=0), axis=1).sum()
    assert s["path_length_m"] == pytest.approx(expected_len, abs=1e-3)
    np.testing.assert_allclose(s["K"], kw.P_RECT[2][:, :3], atol=1e-6)
    assert s["sensors"] == {"camera": True, "lidar": True, "lidar_frames": 5, "poses": "oxts", "oxts": True,
                            "external_poses": False, "sky_masks": 1, "dynamic_masks": 0, "tracklets": True,
                            "gt": True, "gnss": True}
    assert s["instances_per_class"] == {"Car": 1, "Pedestrian": 1}
    assert s["gnss_origin"] == pytest.approx([kw.LAT0, kw.LON0, kw.ALT0])
    json.dumps(s, allow_nan=False)
    text = format_summary(s)
    assert "5 (0000000000 .. 0000000004)" in text and "Car 1, Pedestrian 1" in text and "sky 1/5" in text


def test_info_cli_text_and_json(tmp_path, capsys):
    seq_dir, _ = kw.make_odometry(tmp_path, n=4)
    assert run_guarded(cli, ["info", str(seq_dir), "--json", "--quiet"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["layout"] == "odometry" and s["sequence"] == "07" and s["sensors"]["poses"] == "poses.txt"
    assert run_guarded(cli, ["info", str(tmp_path), "--seq", "07", "--camera", "image_00", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "sequence 07" in out and "camera image_0" in out


def test_info_on_a_map_folder_dispatches_to_the_map_store(tmp_path, capsys, monkeypatch):
    import gsmap.io.map_store as ms

    (tmp_path / "map.json").write_text("{}")
    seen = []
    monkeypatch.setattr(ms, "summarize_map", lambda p: seen.append(p) or {"map": str(p), "nodes": [{"a": 1}]})
    assert run_guarded(cli, ["info", str(tmp_path), "--json", "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out)["map"] == str(tmp_path) and seen == [tmp_path]
    assert run_guarded(cli, ["info", str(tmp_path), "--quiet"]) == 0
    assert "nodes:" in capsys.readouterr().out
