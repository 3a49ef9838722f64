"""Synthesise a short town drive and draw its LiDAR over the camera image
(docs/img/synth_lidar_overlay.png): a quick visual check of the calibration chain.

    .venv/bin/python examples/synth_overlay.py [OUT_PNG] [--scale 1.0]
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from gsmap.config import resolve
from gsmap.synth import PRESETS, synthesize
from gsmap.synth.overlay import lidar_overlay


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", type=Path,
                    default=Path(__file__).resolve().parents[1] / "docs" / "img" / "synth_lidar_overlay.png")
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--preset", default="town")
    ap.add_argument("--frame", type=int, default=2)
    args = ap.parse_args()
    cfg = resolve(PRESETS, args.preset, frames=args.frame + 1, scale=args.scale, queries=1)
    with tempfile.TemporaryDirectory() as tmp:
        drive = synthesize(Path(tmp) / "day", cfg, progress=False)
        lidar_overlay(drive, args.frame, args.out)
    print(args.out)


if __name__ == "__main__":
    main()
