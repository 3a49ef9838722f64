"""Benchmark of relocalization (issue 6). Prints one JSON object and saves it to
bench/results/locate.json.

    python bench/locate.py                 # all presets + the real traffic drive, settings below
    python bench/locate.py --quick         # smaller drives and builds (minutes, not hours)
    python bench/locate.py --presets highway --no-outside --no-kitti   # one part; merged into --out

Parts run separately are merged into --out (when its "quick" setting matches), and
the summary keys are recomputed over every part stored there.

For each synthetic preset: synth a drive, build a map, bake anchors, evaluate
the drive's query set. Out-of-map queries: the query set of a drive with
another seed, evaluated against the town map (every one should fail). The real
KITTI traffic drive: a map from the even frames, the odd frames as queries
against its LiDAR-odometry poses. Per preset the keys median_t_cm,
median_r_deg, mean_t_cm, rmse_t_cm, recall_10cm_1deg, failed_frac; then
out_of_map_failed_frac, false_positive_frac, median_s_per_query, median_iters,
stage_ms, methods (per feature pipeline on town) and machine.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from machine_info import machine  # bench/ is on sys.path when a script runs

ROOT = Path(__file__).resolve().parents[1]
KITTI_TRAFFIC = ROOT / ".." / "shared" / "data" / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_traffic_sync"
KEYS = ("median_t_cm", "median_r_deg", "mean_t_cm", "rmse_t_cm", "recall_10cm_1deg", "failed_frac",
        "false_positive_frac", "median_s_per_query", "median_iters", "queries", "localized")


def odd_frame_queries(drive_path: Path, out: Path) -> Path:
    """A query folder (symlinked images + poses.txt) of the odd frames of a real drive."""
    from gsmap.kitti import read_drive
    from gsmap.reloc.sequence import format_kitti_line

    drive = read_drive(drive_path)
    out.mkdir(parents=True, exist_ok=True)
    lines = []
    for f in drive.frames[1::2]:
        link = out / f"q{f.index:04d}.png"
        if not link.exists():
            link.symlink_to(Path(f.image_path).resolve())
        lines.append(format_kitti_line(f.T_world_cam))
    (out / "poses.txt").write_text("\n".join(lines) + "\n")
    return out


def pick(summary: dict) -> dict:
    return {k: summary.get(k) for k in KEYS} | {"stage_ms": summary.get("stage_ms", {})}


def main() -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--work", type=Path, default=Path("/tmp/gsmap_bench_locate"))
    ap.add_argument("--presets", default="town,boulevard,highway")
    ap.add_argument("--features", default="sift+nn", help="pipelines compared on town (comma-separated)")
    ap.add_argument("--no-kitti", action="store_true")
    ap.add_argument("--no-outside", action="store_true", help="skip the out-of-map query set")
    ap.add_argument("--compare-all", action="store_true",
                    help="compare every --features pipeline on each preset, not only on town")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "locate.json")
    args = ap.parse_args()

    from gsmap.anchors import PRESETS as ANCHOR_PRESETS, bake_anchors
    from gsmap.config import resolve
    from gsmap.reloc.config import PRESETS as LOCATE_PRESETS
    from gsmap.reloc.evaluate import evaluate
    from gsmap.synth import PRESETS as SYNTH_PRESETS, synthesize
    from gsmap.train import PRESETS as BUILD_PRESETS, build_map

    frames, scale, build_preset, iters = (24, 0.5, "fast", 600) if args.quick else (60, 0.5, "default", None)
    loc = resolve(LOCATE_PRESETS, "default")
    result: dict = {"settings": {"frames": frames, "scale": scale, "build_preset": build_preset,
                                 "locate": loc.to_dict(), "quick": args.quick}, "machine": machine()}
    if args.out.is_file():
        old = json.loads(args.out.read_text())
        if old.get("settings", {}).get("quick") == args.quick:
            result = old | {"settings": result["settings"], "machine": result["machine"]}

    def build_and_eval(name: str, drive: Path, queries: Path, build_kw: dict, configs: dict) -> dict:
        map_dir = args.work / f"map_{name}"
        t0 = time.perf_counter()
        if not (map_dir / "map.json").is_file():
            build_map(drive, map_dir, resolve(BUILD_PRESETS, build_preset, iters=iters, **build_kw), overwrite=True)
        t_build = time.perf_counter() - t0
        t0 = time.perf_counter()
        default_bake = resolve(ANCHOR_PRESETS, "default")
        pipelines = tuple(dict.fromkeys([*default_bake.features, *(c.features for c in configs.values())]))
        bake_anchors(map_dir, default_bake.replace(features=pipelines))   # every compared pipeline's features
        t_bake = time.perf_counter() - t0
        m = evaluate(map_dir, queries, args.work / f"eval_{name}", configs=configs)
        m["build_s"], m["bake_s"] = t_build, t_bake
        return m

    maps = {}
    for preset in args.presets.split(","):
        day = args.work / f"drive_{preset}"
        if not (day / "2011_09_26_drive_0001_sync").is_dir():
            synthesize(day, resolve(SYNTH_PRESETS, preset, frames=frames, scale=scale, seed=0), overwrite=True,
                       progress=False)
        drive = day / "2011_09_26_drive_0001_sync"
        compare = preset == "town" or args.compare_all
        # "default": the locate defaults (sift+nn, XFeat fallback); the others one pipeline each
        configs = {"default": loc} | ({n: loc.replace(features=n, fallback="") for n in args.features.split(",")}
                                      if compare else {})
        m = build_and_eval(preset, drive, drive / "queries", {"scale": 1.0}, configs)
        maps[preset] = args.work / f"map_{preset}"
        s = m["methods"]["default"]
        result[preset] = pick(s) | {"build_s": m["build_s"], "bake_s": m["bake_s"]}
        if preset == "town":
            result["methods"] = {k: pick(v) for k, v in m["methods"].items()}
        elif compare:
            result.setdefault("methods_by_preset", {})[preset] = {k: pick(v) for k, v in m["methods"].items()}
        print(json.dumps({preset: result[preset]}), flush=True)

    # Out of map: another seed's queries against the first preset's map.
    if not args.no_outside:
        first = args.presets.split(",")[0]
        other = args.work / "drive_outside"
        if not (other / "2011_09_26_drive_0001_sync").is_dir():
            synthesize(other, resolve(SYNTH_PRESETS, first, frames=frames, scale=scale, seed=97), overwrite=True,
                       progress=False)
        m = evaluate(maps[first], other / "2011_09_26_drive_0001_sync" / "queries", args.work / "eval_outside",
                     configs={"default": loc})
        s = m["methods"]["default"]
        result["out_of_map_failed_frac"] = s["failed_frac"]
        result["out_of_map_queries"] = s["queries"]
        result["out_of_map_localized"] = s["localized"]   # any out-of-map "localized" is a false positive

    if not args.no_kitti and KITTI_TRAFFIC.is_dir():
        q = odd_frame_queries(KITTI_TRAFFIC, args.work / "kitti_traffic_queries")
        m = build_and_eval("kitti_traffic", KITTI_TRAFFIC, q, {"stride": 2, "holdout": 0, "scale": 0.5},
                           {"default": loc})
        s = m["methods"]["default"]
        result["kitti_traffic"] = pick(s) | {"build_s": m["build_s"], "bake_s": m["bake_s"]}

    # Summary over every part stored (this run's and earlier merged ones).
    parts = [result[k] for k in ("town", "boulevard", "highway", "kitti_traffic") if k in result]
    timings = [p for p in parts if p.get("median_s_per_query") is not None]
    all_rows_fp = sum(round(p["false_positive_frac"] * p["queries"]) for p in parts)
    all_queries = sum(p["queries"] for p in parts)
    if "out_of_map_queries" in result:
        all_queries += result["out_of_map_queries"]
        all_rows_fp += result.get("out_of_map_localized",
                                  round((1 - result["out_of_map_failed_frac"]) * result["out_of_map_queries"]))
    result["false_positive_frac"] = all_rows_fp / max(all_queries, 1)
    result["median_s_per_query"] = float(np.median([t["median_s_per_query"] for t in timings]))
    result["median_iters"] = float(np.median([t["median_iters"] for t in timings]))
    stage_keys = sorted({k for t in timings for k in t["stage_ms"]})
    result["stage_ms"] = {k: float(np.median([t["stage_ms"].get(k, 0.0) for t in timings])) for k in stage_keys}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
