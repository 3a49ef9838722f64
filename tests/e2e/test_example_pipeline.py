"""End to end on a tiny synthetic drive through the example script (so it cannot rot):
synth -> build -> bake-anchors -> locate -> eval."""
import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_example_pipeline_runs_end_to_end(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "pipeline.py"), str(tmp_path)],
                          capture_output=True, text=True, timeout=1200, env={"GSMAP_NO_PROGRESS": "1",
                                                                             "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    n_queries = len((tmp_path / "drive" / "2011_09_26_drive_0001_sync" / "queries" / "poses.txt").read_text().split("\n")) - 1
    assert n_queries >= 1
    assert summary["queries"] == min(3, n_queries)        # eval_queries = 3 in examples/tiny.json
    map_dir = tmp_path / "map"
    manifest = json.loads((map_dir / "map.json").read_text())
    assert manifest["nodes"] and manifest["nodes"][0]["num_gaussians"] > 1000
    assert (map_dir / "config.json").is_file()
    anchors = json.loads((map_dir / "anchors" / "anchors.json").read_text())
    assert len(anchors["anchors"]) >= 3
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    rows = json.loads((tmp_path / "eval" / "results_gsmap.json").read_text())
    assert len(rows) == summary["queries"] and {r["status"] for r in rows} <= {"localized", "failed"}
    # whatever it localizes on a tiny 60-iteration map, it must not be a wrong pose
    assert metrics["methods"]["gsmap"]["false_positives"] == 0
    for name in ("report.md", "error_hist.png", "trajectory.png", "recall.png"):
        assert (tmp_path / "eval" / name).is_file(), name


def test_locate_result_schema_is_valid_json_schema():
    schema = json.loads((ROOT / "schemas" / "locate_result.schema.json").read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
