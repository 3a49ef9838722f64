"""`gsmap triangulate` and `gsmap eval --method sfm` through the CLI."""
from __future__ import annotations

import json

from gsmap_cli.common import run_guarded
from gsmap_cli.main import cli


def test_triangulate_then_eval_sfm(tiny_day, tmp_path, capsys):
    drive = tiny_day                      # synthesize returns the drive folder
    out = tmp_path / "pts"
    rc = run_guarded(cli, ["triangulate", str(drive), "-o", str(out), "--quiet", "--text", "--max-pair-dist", "8"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["points"] > 30 and (out / "sparse" / "points3D.txt").is_file()
    rc = run_guarded(cli, ["triangulate", str(drive), "-o", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "already holds" in err and len(err.strip().splitlines()) == 1
    rc = run_guarded(cli, ["eval", str(out), str(drive / "queries"), "--method", "sfm", "-o", str(tmp_path / "ev"),
                           "--quiet"])
    assert rc == 0, capsys.readouterr().err
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert m["method"] == "sfm" and m["methods"]["sift+nn"]["queries"] == 2


def test_triangulate_drive_without_poses_exits_2(tiny_day, tmp_path, capsys):
    import shutil

    day = tmp_path / "day"
    shutil.copytree(tiny_day.parent, day)
    drive = day / tiny_day.name
    shutil.rmtree(drive / "oxts")
    rc = run_guarded(cli, ["triangulate", str(drive), "-o", str(tmp_path / "p"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "poses" in err and len(err.strip().splitlines()) == 1
