"""Helpers of the reliability tests: the CLI as a subprocess, tiny synthetic drives."""
from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "anchors"))
import anchor_fixtures as corridor  # noqa: E402,F401  (the corridor map of the anchor tests)

# Small enough for CI on two cores: 6 frames at 186x56, 40 iterations, a checkpoint every 5.
SYNTH = dict(frames=6, scale=0.15, queries=3, supersample=1, shadows=False)
BUILD_ARGS = ["--iters", "40", "--holdout", "3", "--scale", "1", "--checkpoint-every", "5", "--no-deformable"]
ENV = {**os.environ, "GSMAP_NO_PROGRESS": "1"}


def gsmap_argv(*args) -> list[str]:
    """`gsmap ARGS...` as the console script runs it."""
    return [sys.executable, "-m", "gsmap_cli.main", *map(str, args)]


def gsmap(*args, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(gsmap_argv(*args), capture_output=True, text=True, timeout=timeout, env=ENV)


def synth_drive(root: Path, preset: str, seed: int = 0, **kw) -> Path:
    from gsmap.synth import PRESETS, synthesize

    cfg = PRESETS[preset].replace(**{**SYNTH, **kw}, seed=seed)
    return synthesize(root, cfg, progress=False)


@dataclass
class TownMap:
    drive: Path
    map_dir: Path
    build_s: float
    bake_s: float


def render_corridor(map_dir: Path, T_world_cam, scale: int = 1):
    """uint8 [H*scale, W*scale, 3] view of the corridor map from T_world_cam (a query with known pose)."""
    import numpy as np

    from gsmap.anchors.render import render_static_rgbd
    from gsmap.geometry import invert_T, scale_intrinsics
    from gsmap.io.map_store import load_map

    K = scale_intrinsics(corridor.K, scale, scale)
    rgb, _, _ = render_static_rgbd(load_map(map_dir), K, invert_T(T_world_cam), corridor.W * scale, corridor.H * scale)
    return (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)


def snapshot(root: Path, folders: bool = True) -> dict[str, tuple[int, int]]:
    """Every file (and folder) under root: (size, mtime_ns)."""
    out = {}
    for dirpath, dirs, files in os.walk(root):
        for n in (dirs if folders else []) + files:
            p = Path(dirpath) / n
            st = p.stat()
            out[str(p.relative_to(root))] = (st.st_size if p.is_file() else 0, st.st_mtime_ns)
    return out
