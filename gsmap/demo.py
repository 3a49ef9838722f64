"""`gsmap demo`: synth -> build -> bake-anchors -> eval on small defaults.

A first look at the whole method in minutes on a laptop CPU: a short synthetic
town drive at low resolution, a `fast` build, the default anchor library and the
synthetic query set. Every stage writes into one folder, with its resolved
config next to its outputs.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gsmap.config import Config

log = logging.getLogger("gsmap.demo")


@dataclass(frozen=True)
class DemoConfig(Config):
    preset: str = "town"          # synthetic scene preset
    frames: int = 24
    scale: float = 0.5
    seed: int = 0
    build_preset: str = "fast"
    build_iters: int | None = 600   # the fast preset at fewer iterations: minutes on a laptop CPU
    anchor_preset: str = "default"
    locate_preset: str = "default"
    queries: int | None = None    # evaluate only the first N queries


def run_demo(out_dir: str | Path, config: DemoConfig | None = None, on_stage=None) -> dict[str, Any]:
    """Run the pipeline end to end; returns {paths..., metrics, seconds per stage}.
    `on_stage(name, text)` is told what each stage produced, as it finishes."""
    from gsmap.anchors import PRESETS as ANCHOR_PRESETS, bake_anchors
    from gsmap.config import resolve
    from gsmap.reloc.config import PRESETS as LOCATE_PRESETS
    from gsmap.reloc.evaluate import evaluate
    from gsmap.synth import PRESETS as SYNTH_PRESETS, synthesize
    from gsmap.train import PRESETS as BUILD_PRESETS, build_map

    cfg = config or DemoConfig()
    out = Path(out_dir)
    seconds: dict[str, float] = {}

    t0 = time.perf_counter()
    synth_cfg = resolve(SYNTH_PRESETS, cfg.preset, frames=cfg.frames, scale=cfg.scale, seed=cfg.seed)
    drive_dir = synthesize(out / "drive", synth_cfg, overwrite=True)
    seconds["synth"] = time.perf_counter() - t0
    from gsmap.kitti import read_drive
    from gsmap.kitti.summary import format_summary, summarize_drive

    drive_summary = format_summary(summarize_drive(read_drive(drive_dir)))
    if on_stage:
        on_stage("drive", drive_summary)

    t0 = time.perf_counter()
    build_cfg = resolve(BUILD_PRESETS, cfg.build_preset, scale=1.0, iters=cfg.build_iters)
    map_dir = build_map(drive_dir, out / "map", build_cfg, overwrite=True)
    seconds["build"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    bake_anchors(map_dir, resolve(ANCHOR_PRESETS, cfg.anchor_preset))
    seconds["bake_anchors"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    loc_cfg = resolve(LOCATE_PRESETS, cfg.locate_preset)
    metrics = evaluate(map_dir, Path(drive_dir) / "queries", out / "eval", configs={loc_cfg.features: loc_cfg},
                       limit=cfg.queries)
    seconds["eval"] = time.perf_counter() - t0
    return {"drive": str(drive_dir), "drive_summary": drive_summary, "map": str(map_dir), "eval": str(out / "eval"), "metrics": metrics,
            "seconds": seconds}
