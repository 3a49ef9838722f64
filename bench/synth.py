"""Synthesis speed: 60 frames at scale 0.5 (queries included) per preset.

    .venv/bin/python bench/synth.py [--repeats 3] [--frames 60] [--scale 0.5]

Prints one JSON object and saves it to bench/results/synth.json: the median
wall time of `repeats` runs per preset under `seconds_60_frames_scale_0.5`
(every run's time under `runs`), with frames, scale, CPU time and the machine.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

from gsmap.config import resolve
from gsmap.synth import PRESETS, synthesize
from machine_info import machine  # bench/ is on sys.path when a script runs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--scale", type=float, default=0.5)
    ap.add_argument("--presets", default="town,boulevard,highway")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "synth.json")
    args = ap.parse_args()
    res = {"frames": args.frames, "scale": args.scale, "machine": machine(),
           f"seconds_{args.frames}_frames_scale_{args.scale:g}": {}, "cpu_seconds": {}, "runs": {}, "queries": {}}
    key = f"seconds_{args.frames}_frames_scale_{args.scale:g}"
    for preset in args.presets.split(","):
        cfg = resolve(PRESETS, preset, frames=args.frames, scale=args.scale)
        walls, cpus = [], []
        for _ in range(args.repeats):
            with tempfile.TemporaryDirectory() as tmp:
                t0, c0 = time.perf_counter(), time.process_time()
                drive = synthesize(Path(tmp) / "day", cfg, progress=False)
                walls.append(time.perf_counter() - t0)
                cpus.append(time.process_time() - c0)
                res["queries"][preset] = len(json.loads((drive / "queries/queries.json").read_text())["queries"])
        res[key][preset] = round(statistics.median(walls), 2)
        res["cpu_seconds"][preset] = round(statistics.median(cpus), 2)
        res["runs"][preset] = [round(w, 2) for w in walls]
    res["machine"]["load_avg_at_end"] = list(os.getloadavg())
    print(json.dumps(res, indent=2))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from gsmap.io.atomic import atomic_write_json
    atomic_write_json(args.out, res)


if __name__ == "__main__":
    main()
