"""Drive gsmap through its library API (no CLI): synth -> build -> bake anchors
-> locate one query -> evaluate a few queries.

    .venv/bin/python examples/pipeline.py OUT_DIR [--config examples/tiny.json]

The config file holds the knobs of each stage (see examples/tiny.json); every
stage writes its resolved config next to its outputs.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from gsmap.anchors import PRESETS as ANCHOR_PRESETS, bake_anchors
from gsmap.config import resolve
from gsmap.reloc.config import PRESETS as LOCATE_PRESETS
from gsmap.reloc.evaluate import evaluate, list_queries
from gsmap.reloc.locate import locate
from gsmap.synth import PRESETS as SYNTH_PRESETS, synthesize
from gsmap.train import PRESETS as BUILD_PRESETS, build_map


def main(out: Path, conf: dict) -> dict:
    drive = synthesize(out / "drive", resolve(SYNTH_PRESETS, conf["synth"].pop("preset"), **conf["synth"]),
                       overwrite=True, progress=False)
    map_dir = build_map(drive, out / "map", resolve(BUILD_PRESETS, conf["build"].pop("preset"), **conf["build"]),
                        overwrite=True)
    bake_anchors(map_dir, resolve(ANCHOR_PRESETS, conf["anchors"].pop("preset"), **conf["anchors"]))
    loc_cfg = resolve(LOCATE_PRESETS, conf["locate"].pop("preset"), **conf["locate"])
    images, _ = list_queries(drive / "queries")
    one = locate(map_dir, images[0], loc_cfg)
    metrics = evaluate(map_dir, drive / "queries", out / "eval", configs={"gsmap": loc_cfg},
                       limit=conf.get("eval_queries"))
    return {"drive": str(drive), "map": str(map_dir), "first_query": one, "metrics": metrics}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--config", type=Path, default=Path(__file__).with_name("tiny.json"))
    args = ap.parse_args()
    res = main(args.out, json.loads(args.config.read_text()))
    s = res["metrics"]["methods"]["gsmap"]
    print(json.dumps({"first_query_status": res["first_query"]["status"], "localized": s["localized"],
                      "queries": s["queries"], "median_t_cm": s.get("median_t_cm")}, indent=2))
