"""`gsmap bake-anchors` end to end on a tiny map, and its bad-input exits."""
import json

from gsmap_cli.common import run_guarded
from gsmap_cli.main import cli

from anchor_fixtures import make_map


def test_bake_anchors_command(tmp_path, capsys):
    m = make_map(tmp_path / "MAP")
    rc = run_guarded(cli, ["bake-anchors", str(m), "--spacing", "6", "--lateral", "0", "--yaw", "-5,5",
                           "--features", "sift", "--vlad-k", "8", "--backend", "cpu", "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "6 anchors" in out and "vlad-sift" in out
    cfg = json.loads((m / "anchors" / "config.json").read_text())
    assert cfg["spacing"] == 6.0 and cfg["yaw"] == [-5.0, 5.0] and cfg["features"] == ["sift"]
    from gsmap.io.map_store import summarize_map

    assert summarize_map(m)["anchors"]["count"] == 6


def test_bad_input_exits_2_with_one_line(tmp_path, capsys):
    m = make_map(tmp_path / "MAP")
    assert run_guarded(cli, ["bake-anchors", str(m), "--spacing", "-1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "spacing" in err and len(err.strip().splitlines()) == 1
    assert run_guarded(cli, ["bake-anchors", str(tmp_path / "nope"), "--quiet"]) == 2
    assert "map folder not found" in capsys.readouterr().err
    assert run_guarded(cli, ["bake-anchors", str(m), "--lateral", "a,b", "--quiet"]) == 2
    assert run_guarded(cli, ["bake-anchors", str(m), "--features", "nosuch+thing", "--quiet"]) == 2
    assert "unknown feature pipeline" in capsys.readouterr().err
