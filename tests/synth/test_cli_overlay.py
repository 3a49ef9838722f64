"""`gsmap synth` on the command line, and the LiDAR overlay picture."""
from __future__ import annotations

import numpy as np

from gsmap_cli.main import cli
from gsmap_cli.common import run_guarded

from gsmap.synth.overlay import lidar_overlay


def test_cli_writes_a_drive_and_refuses_to_clobber(tmp_path, capsys):
    out = tmp_path / "day"
    args = ["synth", str(out), "--frames", "2", "--scale", "0.1", "--queries", "1", "--quiet"]
    assert run_guarded(cli, args) == 0
    drive = out / "2011_09_26_drive_0001_sync"
    assert str(drive) in capsys.readouterr().out
    assert len(list((drive / "image_02/data").glob("*.png"))) == 2
    assert run_guarded(cli, args) == 2
    assert "not empty" in capsys.readouterr().err
    assert run_guarded(cli, args + ["--overwrite"]) == 0
    assert run_guarded(cli, ["synth", str(tmp_path / "x"), "--preset", "mars"]) == 2


def test_cli_help_shows_defaults(capsys):
    assert run_guarded(cli, ["synth", "--help"]) == 0
    text = capsys.readouterr().out
    assert "--preset" in text and "default: 60" in text and "town|boulevard|highway" in text


def test_overlay_draws_points(tiny_drive, tmp_path):
    from gsmap.io.images import read_rgb

    pic = lidar_overlay(tiny_drive, 1, tmp_path / "o.png")
    base = (read_rgb(tiny_drive / "image_02/data/0000000001.png") * 255 + 0.5).astype(np.uint8)
    assert pic.shape == base.shape
    changed = np.any(pic != base, axis=2)
    assert 0.05 < changed.mean() < 0.9
    # LiDAR covers elevations +2..-24.8 deg only: the top of the image stays untouched
    assert changed[: pic.shape[0] // 5].mean() < 0.02
    assert (tmp_path / "o.png").is_file()
