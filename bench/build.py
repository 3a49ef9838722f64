"""Benchmark of `gsmap build` (issue 4): time, held-out PSNR/SSIM, depth error,
rigid-node gain on dynamic pixels and peak memory.

    .venv/bin/python bench/build.py [--quick] [--out bench/results/build.json]

Full run: synthetic town (60 frames, scale 0.5) with presets fast and default,
a background-only fast build of the same drive (rigid-node gain), the fast
preset on the boulevard and highway presets, and the real traffic drive in
../shared/data/kitti_raw, and 300 steps on a full-resolution (1242x375) town
drive for peak memory. --quick: 20 frames, fewer iterations, town only (+ the
real drive at 20 frames), a few minutes. --parts runs a subset and keeps the
other results from --out (timings want a quiet machine, PSNR and memory do
not). Each build runs in a child process so its peak memory (ru_maxrss) and
CPU time are its own. Prints one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REAL = (ROOT / ".." / "shared" / "data" / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_traffic_sync").resolve()

CHILD = r"""
import json, resource, sys, time
from pathlib import Path
from gsmap.config import resolve
from gsmap.train import PRESETS, build_map
drive, out, preset, over = sys.argv[1], sys.argv[2], sys.argv[3], json.loads(sys.argv[4])
cfg = resolve(PRESETS, preset, **over)
t = time.time()
build_map(Path(drive), Path(out), cfg, overwrite=True, preset=preset)
m = json.loads((Path(out) / "metrics.json").read_text())
m["wall_seconds"] = time.time() - t
ru = resource.getrusage(resource.RUSAGE_SELF)
m["peak_gib"] = ru.ru_maxrss / 2**20
m["cpu_seconds"] = ru.ru_utime + ru.ru_stime
print("RESULT " + json.dumps({k: v for k, v in m.items() if k not in ("per_frame", "history")}))
"""


def run_build(drive: Path, out: Path, preset: str, **over) -> dict:
    env = dict(os.environ, GSMAP_NO_PROGRESS="1")
    p = subprocess.run([sys.executable, "-c", CHILD, str(drive), str(out), preset, json.dumps(over)],
                       capture_output=True, text=True, env=env, cwd=ROOT)
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    return {"error": (p.stderr.strip().splitlines() or ["failed"])[-1][:300]}


def synth(out: Path, preset: str, frames: int, scale: float) -> Path:
    """A synthetic drive, reused when the folder already holds one."""
    from gsmap.config import resolve
    from gsmap.synth import PRESETS, synthesize

    existing = next((out / preset).glob("*_drive_*_sync"), None) if (out / preset).is_dir() else None
    if existing is not None:
        return existing
    return Path(synthesize(out / preset, resolve(PRESETS, preset, frames=frames, scale=scale), overwrite=True))


def machine() -> dict:
    import torch

    return {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "torch_threads": int(os.environ.get("GSMAP_TORCH_THREADS", "1")), "python": platform.python_version(),
            "torch": torch.__version__, "cuda": torch.cuda.is_available(),
            "load_avg_at_start": os.getloadavg()[0]}


PARTS = ("fast", "background", "default", "presets", "fullres", "real")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "build.json")
    ap.add_argument("--work", type=Path, default=None, help="Scratch folder (default: a temp dir)")
    ap.add_argument("--skip-default", action="store_true", help="Leave out the 30-minute default-preset run")
    ap.add_argument("--parts", default=",".join(PARTS),
                    help="which builds to run (" + ", ".join(PARTS) + "); the others' results are kept from --out, "
                         "so timing runs can wait for a quiet machine while quality runs go ahead")
    a = ap.parse_args(argv)
    parts = {p.strip() for p in a.parts.split(",") if p.strip()}
    if unknown := parts - set(PARTS):
        ap.error(f"unknown --parts {sorted(unknown)}; choose from {', '.join(PARTS)}")
    if a.quick or a.skip_default:
        parts.discard("default")
    work = a.work or Path(tempfile.mkdtemp(prefix="gsmap_bench_build_"))
    old = json.loads(a.out.read_text()) if a.out.is_file() and parts != set(PARTS) else {}
    res: dict = {**old, "quick": a.quick, "drives": dict(old.get("drives", {}))}
    res["machine"] = machine()
    res.setdefault("part_machines", {})
    frames = 20 if a.quick else 60
    t0 = time.time()
    town = synth(work / "drives", "town", frames, 0.5)
    fast_over = {"iters": 400} if a.quick else {}

    def ran(part: str) -> None:
        res["part_machines"][part] = {"load_avg_at_start": res["machine"]["load_avg_at_start"],
                                      "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}

    def record(preset: str, r: dict) -> dict:
        """The town build of a preset: its row and headline keys."""
        res[f"town_{preset}"] = r
        res[f"{preset}_minutes"] = r.get("wall_seconds", float("nan")) / 60
        res[f"{preset}_cpu_minutes"] = r.get("cpu_seconds", float("nan")) / 60
        res[f"{preset}_psnr"] = r.get("psnr")
        res[f"{preset}_ssim"] = r.get("ssim")
        res["drives"][f"town/{preset}"] = r.get("psnr")
        return r

    if "fast" in parts:
        r = record("fast", run_build(town, work / "town_fast", "fast", **fast_over))
        res["depth_median_rel_err"] = r.get("depth_gt_median_rel")
        res["peak_gib"] = r.get("peak_gib")
        ran("fast")
    if "background" in parts:
        bg = run_build(town, work / "town_fast_bg", "fast", rigid_nodes=False, deformable_nodes=False, **fast_over)
        res["town_fast_background_only"] = bg
        fast = res.get("town_fast", {})
        if fast.get("psnr_dynamic") is not None and bg.get("psnr_dynamic") is not None:
            res["dynamic_psnr_gain_db"] = fast["psnr_dynamic"] - bg["psnr_dynamic"]
            res["dynamic_psnr_gain_note"] = "town fast build with rigid+deformable nodes vs a background-only build"
        ran("background")
    if "default" in parts:
        d = record("default", run_build(town, work / "town_default", "default"))
        res["default_depth_median_rel_err"] = d.get("depth_gt_median_rel")
        res.pop("default_note", None)
        ran("default")
    if "presets" in parts and not a.quick:
        for preset in ("boulevard", "highway"):
            dr = synth(work / "drives", preset, frames, 0.5)
            r = run_build(dr, work / f"{preset}_fast", "fast")
            res[f"{preset}_fast"] = r
            res["drives"][f"{preset}/fast"] = r.get("psnr")
        ran("presets")
    if "fullres" in parts and not a.quick:
        full_drive = synth(work / "drives_full", "town", frames, 1.0)
        full = run_build(full_drive, work / "town_full_res", "fast", scale=1.0, iters=300)
        res["town_full_res"] = full
        res["peak_gib_full_resolution"] = full.get("peak_gib")
        res.pop("peak_gib_note", None)
        ran("fullres")
    if "real" in parts and REAL.is_dir():
        over = {"frames": "0:20", "iters": 300} if a.quick else {}
        rr = run_build(REAL, work / "real_traffic", "fast", **over)
        res["real_traffic"] = rr
        res["drives"]["kitti_raw/traffic/fast"] = rr.get("psnr")
        ran("real")
    res["total_minutes"] = (time.time() - t0) / 60
    a.out.parent.mkdir(parents=True, exist_ok=True)
    from gsmap.io.atomic import atomic_write_json

    clean = json.loads(json.dumps(res, default=float).replace("NaN", "null"))
    atomic_write_json(a.out, clean)
    print(json.dumps(clean, indent=2))
    return clean


if __name__ == "__main__":
    main()
