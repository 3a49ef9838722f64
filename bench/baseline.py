"""The hloc-style `sfm` baseline against gsmap (issue 9): one table, same queries, same features.

Query sets:
  odometry_s1    ../shared/data/kitti_odometry/sequences/s1 (grayscale, no LiDAR, GPS/INS poses):
                 triangulate every second frame, localize the others
  kitti_traffic  ../shared/data/kitti_raw/.../2011_09_26_drive_traffic_sync: map from the even
                 frames, localize the odd ones (errors against its LiDAR-odometry poses)
  town, boulevard, highway
                 `gsmap synth` drives (scale 0.5, --frames), all frames mapped, their queries/ localized

Methods: `sfm` (gsmap.sfm.SfmSession on the triangulated model, no rendering); with `--gsmap`,
`gsmap` and `single-shot` (LocateSession, max_iters 0 for single-shot) on the drive's LiDAR map
(the bench/locate.py --quick map when its work folder holds one, else built here with the same
settings) and, for the `--lidar-free` sets and drives without LiDAR, "(LiDAR-free)" rows on a map
built with the LiDAR ignored, initialised from the same triangulated points. Each map's held-out
PSNR and anchor depth error against ground truth are reported under `maps`. Prints one JSON
object, saves bench/results/baseline.json.

    python bench/baseline.py [--work DIR] [--sets odometry_s1,kitti_traffic,town,...] [--gsmap]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import traceback
from pathlib import Path

import numpy as np
from machine_info import machine  # bench/ is on sys.path when a script runs

ROOT = Path(__file__).resolve().parents[1]
DATA = (ROOT / ".." / "shared" / "data").resolve()
ODOMETRY = DATA / "kitti_odometry" / "sequences" / "s1"
TRAFFIC = DATA / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_traffic_sync"
SYNTH = ("town", "boulevard", "highway")
KEYS = ("queries", "localized", "failed_frac", "median_t_cm", "mean_t_cm", "rmse_t_cm", "median_r_deg",
        "mean_r_deg", "recall_1cm_1deg", "recall_5cm_0p5deg", "recall_10cm_1deg", "false_positive_frac",
        "median_s_per_query", "stage_ms", "load_ms")


def localize_all(session, queries: list[tuple[str, np.ndarray, np.ndarray]], K: np.ndarray | None) -> dict:
    """queries: (name, image [H,W,3], T_world_cam_gt) -> summary (gsmap.reloc.evaluate statistics)."""
    from gsmap.geometry import pose_error
    from gsmap.reloc.evaluate import summarize_errors

    rows = []
    for name, image, T_gt in queries:
        t0 = time.perf_counter()
        res = session.locate(image, K=K, query_name=name)
        row = {"query": name, "status": res["status"], "reason": res.get("reason"),
               "iterations": res.get("num_iterations", 0), "time_s": time.perf_counter() - t0,
               "timings_ms": res["timings_ms"]}
        if res["status"] == "localized":
            te, re = pose_error(np.array(res["T_world_cam"]), T_gt)
            row["t_err_m"], row["r_err_deg"] = te, math.degrees(re)
        rows.append(row)
    s = summarize_errors(rows)
    s["load_ms"] = session.load_ms
    s["failures"] = sorted({r["reason"] for r in rows if r["status"] != "localized"})[:5]
    return {k: s[k] for k in (*KEYS, "failures") if k in s}


def point_depth_check(points_dir: Path, gt_depth_dir: Path | None) -> dict | None:
    """Median / p90 relative depth error of the points against ground-truth depth (synthetic drives)."""
    if gt_depth_dir is None or not gt_depth_dir.is_dir():
        return None
    from gsmap.io.exr import read_depth_exr
    from gsmap.sfm import load_point_map
    from gsmap.sfm.model import observation_depth_errors

    def gt(name: str):
        p = gt_depth_dir / (Path(name).stem + ".exr")
        return read_depth_exr(p) if p.is_file() else None

    rel = observation_depth_errors(load_point_map(points_dir), gt)
    if not len(rel):
        return None
    return {"observations": int(len(rel)), "median_rel_depth_err": float(np.median(rel)),
            "p90_rel_depth_err": float(np.percentile(rel, 90)), "frac_within_10pct": float(np.mean(rel < 0.1))}


def lidar_free(drive):
    """The same drive with its LiDAR ignored (what a camera-only user has)."""
    from dataclasses import replace

    return replace(drive, frames=[replace(f, lidar_path=None, T_world_lidar=None) for f in drive.frames])


def build_and_bake(drive, map_dir: Path, args, **over) -> dict:
    """A map of preset --build-preset (fast: the bench/locate.py --quick settings) with anchors;
    reused when present."""
    from gsmap.anchors import PRESETS as ANCHOR_PRESETS, bake_anchors
    from gsmap.config import resolve
    from gsmap.train import PRESETS, build_map

    t0 = time.perf_counter()
    if not (map_dir / "map.json").is_file():
        build_map(drive, map_dir, resolve(PRESETS, args.build_preset, iters=args.iters or None, **over),
                  overwrite=True, preset=args.build_preset)
    build_s = time.perf_counter() - t0
    bake_anchors(map_dir, resolve(ANCHOR_PRESETS, "default"))
    m = json.loads((map_dir / "metrics.json").read_text())
    info = {"map": str(map_dir), "init": json.loads((map_dir / "map.json").read_text()).get("init"),
            "build_s": round(build_s, 1), "steps": m.get("steps"), "gaussians": m.get("gaussians"),
            "heldout_psnr": m.get("psnr"), "heldout_ssim": m.get("ssim"), "eval_set": m.get("eval_set"),
            "render_depth_vs_gt_median_rel": m.get("depth_gt_median_rel")}
    return info


def anchor_depth_vs_gt(map_dir: Path, drive_dir: Path | None) -> float | None:
    if drive_dir is None or not (drive_dir / "gt" / "depth").is_dir():
        return None
    from anchors import depth_error  # bench/anchors.py

    from gsmap.anchors import AnchorLibrary

    return depth_error(AnchorLibrary.load(map_dir), drive_dir).get("depth_median_rel_err")


def gsmap_rows(name: str, mapping, points_dir: Path, work: Path, queries, K, args, lidar_map: Path | None,
               build_over: dict, gt_drive_dir: Path | None, kept_lidar: dict | None = None) -> tuple[dict, dict]:
    """gsmap and single-shot rows on the LiDAR map (drives that have LiDAR; `kept_lidar`: those rows
    taken from a previous run instead) and on a LiDAR-free map initialised from the same triangulated
    points (`--lidar-free` sets)."""
    from gsmap.reloc.config import LocateConfig
    from gsmap.reloc.locate import LocateSession

    rows, maps = ({}, {}) if kept_lidar is None else (dict(kept_lidar["rows"]), {"lidar": kept_lidar["map"]})
    if not args.gsmap:
        why = "pass --gsmap (builds maps: minutes each on 2 cores)"
        return {**{m: {"status": "not run", "why": why} for m in ("gsmap", "single-shot")}, **rows}, maps
    todo = []
    if mapping.has_lidar and kept_lidar is None:
        todo.append(("", lidar_map or work / "map_lidar", mapping, {}))
    if name in args.lidar_free or not mapping.has_lidar:
        todo.append((" (LiDAR-free)", work / "map_lidar_free", lidar_free(mapping),
                     {"init": "triangulated", "init_points": str(points_dir / "points.ply")}))
    for suffix, map_dir, drive, init_over in todo:
        try:
            info = build_and_bake(drive, map_dir, args, **build_over, **init_over)
            info["anchor_depth_vs_gt_median_rel"] = anchor_depth_vs_gt(map_dir, gt_drive_dir)
            maps["lidar" if not suffix else "lidar_free"] = info
            for method, lc in (("gsmap", LocateConfig(features=args.features)),
                               ("single-shot", LocateConfig(features=args.features, max_iters=0))):
                rows[method + suffix] = localize_all(LocateSession(map_dir, lc), queries, K)
        except Exception as e:  # recorded, not hidden: the table says why the row is missing
            why = f"not available: {type(e).__name__}: {str(e).splitlines()[0][:200] if str(e) else ''}"
            traceback.print_exc(file=sys.stderr)
            for method in ("gsmap", "single-shot"):
                rows[method + suffix] = {"status": "not available", "why": why}
    return rows, maps


def kept_lidar_rows(prev: dict | None, args) -> dict:
    """The LiDAR map's rows and map entry of a previous run of this set, when it ran the same drive
    settings and build preset (--keep-lidar-rows); a clear error otherwise."""
    same = {"preset": args.build_preset, "iters": args.iters or None, "synth_frames": args.synth_frames}
    if not prev or prev.get("build") != same or "lidar" not in prev.get("maps", {}):
        raise SystemExit(f"--keep-lidar-rows: {args.out} has no LiDAR rows of a run with {same}; run without it")
    rows = {k: v for k, v in prev["methods"].items() if k in ("gsmap", "single-shot")}
    return {"rows": rows, "map": dict(prev["maps"]["lidar"], kept_from_run=prev.get("ran"))}


def run_set(name: str, drive, map_idx: list[int], queries, K, work: Path, args, gt_drive_dir: Path | None = None,
            lidar_map: Path | None = None, build_over: dict | None = None, kept_lidar: dict | None = None) -> dict:
    from gsmap.reloc.config import LocateConfig
    from gsmap.sfm import SfmSession, TriangulateConfig, triangulate_drive

    work.mkdir(parents=True, exist_ok=True)
    points = work / "points"
    mapping = drive.subset(map_idx)
    t0 = time.perf_counter()
    tcfg = TriangulateConfig(features=args.features)
    triangulate_drive(mapping, points, tcfg, overwrite=True)
    tri_s = time.perf_counter() - t0
    stats = json.loads((points / "stats.json").read_text())
    out = {"mapping_frames": len(map_idx), "queries": len(queries), "triangulate_s": tri_s,
           "triangulation": {k: stats[k] for k in ("pairs", "points", "observations", "mean_track_length",
                                                   "mean_reproj_px", "median_depth_m")},
           "methods": {}}
    dc = point_depth_check(points, gt_drive_dir / "gt" / "depth" if gt_drive_dir else None)
    if dc:
        out["triangulation"]["vs_gt_depth"] = dc
    lc = LocateConfig(features=args.features)
    out["methods"]["sfm"] = localize_all(SfmSession(points, lc), queries, K)
    rows, maps = gsmap_rows(name, mapping, points, work, queries, K, args, lidar_map, build_over or {}, gt_drive_dir,
                            kept_lidar)
    out["methods"].update(rows)
    out["maps"] = maps
    for method, r in out["methods"].items():
        print(f"[{name}] {method}: {json.dumps({k: r.get(k) for k in ('median_t_cm', 'median_r_deg', 'recall_10cm_1deg', 'failed_frac')})}",
              file=sys.stderr)
    return out


def held_out_queries(drive, idx: list[int]):
    return [(drive.frames[i].image_path.name, drive.load_image(i), np.asarray(drive.frames[i].T_world_cam)) for i in idx]


def folder_queries(qdir: Path):
    from gsmap.io.images import read_rgb
    from gsmap.reloc.evaluate import list_queries

    images, poses = list_queries(qdir)
    return [(p.name, read_rgb(p), T) for p, T in zip(images, poses)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/gsmap_bench_baseline"))
    ap.add_argument("--sets", default="odometry_s1,kitti_traffic,town,boulevard,highway")
    ap.add_argument("--features", default="sift+nn")
    ap.add_argument("--synth-frames", type=int, default=24)
    ap.add_argument("--synth-scale", type=float, default=0.5)
    ap.add_argument("--iters", type=int, default=600,
                    help="build steps (bench/locate.py --quick uses 600); 0 = the preset's own")
    ap.add_argument("--build-preset", default="fast", choices=("fast", "default"),
                    help="build preset of the maps built here (default: bench/locate.py's full run)")
    ap.add_argument("--gsmap", action="store_true", help="also the gsmap and single-shot rows (builds maps)")
    ap.add_argument("--lidar-free", default="odometry_s1,town",
                    help="sets that also get a LiDAR-free map from the triangulated points")
    ap.add_argument("--locate-work", type=Path, default=Path("/tmp/gsmap_bench_locate"),
                    help="bench/locate.py --quick work folder: its synthetic drives and LiDAR maps are reused")
    ap.add_argument("--keep-lidar-rows", action="store_true",
                    help="synthetic sets: take the LiDAR map's rows from --out's previous run of the set (same "
                         "drive settings) instead of rebuilding that map; only the LiDAR-free map is built")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "baseline.json")
    args = ap.parse_args()
    args.lidar_free = {s.strip() for s in args.lidar_free.split(",") if s.strip()}
    os.environ.setdefault("GSMAP_NO_PROGRESS", "1")
    from gsmap.kitti import read_drive

    sets = [s.strip() for s in args.sets.split(",") if s.strip()]
    result: dict = {"features": args.features, "build": {"preset": args.build_preset, "iters": args.iters or None},
                    "sets": {}}
    previous: dict = {}
    if args.out.is_file():
        # A run over some sets keeps the others' rows (each set says when it ran).
        old = json.loads(args.out.read_text())
        previous = old.get("sets", {})
        result["sets"] = {k: v for k, v in old.get("sets", {}).items() if k not in sets}
        for v in result["sets"].values():   # sets of runs before per-set build settings: the run's own
            v.setdefault("build", old.get("build"))
    t_all = time.perf_counter()
    for name in sets:
        work = args.work / name
        try:
            if name == "odometry_s1":
                if not ODOMETRY.is_dir():
                    result["sets"][name] = {"status": "skipped", "why": f"{ODOMETRY} not found"}
                    continue
                d = read_drive(ODOMETRY)
                idx = list(range(len(d.frames)))
                result["sets"][name] = run_set(name, d, idx[::2], held_out_queries(d, idx[1::2]), d.K, work, args,
                                               build_over={"holdout": 0})
                result["sets"][name]["ground_truth"] = "KITTI odometry GPS/INS poses (poses/s1.txt)"
            elif name == "kitti_traffic":
                if not TRAFFIC.is_dir():
                    result["sets"][name] = {"status": "skipped", "why": f"{TRAFFIC} not found"}
                    continue
                d = read_drive(TRAFFIC)
                idx = list(range(len(d.frames)))
                # bench/locate.py builds this map from the whole drive with stride 2: the same even frames.
                reuse = args.locate_work / "map_kitti_traffic"
                result["sets"][name] = run_set(name, d, idx[::2], held_out_queries(d, idx[1::2]), d.K, work, args,
                                               lidar_map=reuse if (reuse / "map.json").is_file() else None,
                                               build_over={"holdout": 0, "scale": 0.5})
                result["sets"][name]["ground_truth"] = "LiDAR-odometry poses (poses_lidar_odometry.txt)"
            elif name in SYNTH:
                from gsmap.config import resolve
                from gsmap.synth import PRESETS, synthesize

                shared = args.locate_work / f"drive_{name}" / "2011_09_26_drive_0001_sync"
                lidar_map = args.locate_work / f"map_{name}"
                if shared.is_dir() and (lidar_map / "map.json").is_file():
                    drive_dir = shared        # the same drive, map and queries as bench/locate.py
                else:
                    day = args.work / f"synth_{name}"
                    drive_dir = next(day.glob("*_drive_*_sync"), None) if day.is_dir() else None
                    if drive_dir is None:
                        cfg = resolve(PRESETS, name, frames=args.synth_frames, scale=args.synth_scale, seed=0)
                        drive_dir = synthesize(day, cfg, progress=False)
                    lidar_map = None
                d = read_drive(drive_dir)
                q = folder_queries(drive_dir / "queries")
                kept = kept_lidar_rows(previous.get(name), args) if args.keep_lidar_rows else None
                result["sets"][name] = run_set(name, d, list(range(len(d.frames))), q, None, work, args,
                                               gt_drive_dir=drive_dir, lidar_map=lidar_map,
                                               build_over={"scale": 1.0}, kept_lidar=kept)
                result["sets"][name]["ground_truth"] = "synthetic (exact)"
            else:
                result["sets"][name] = {"status": "skipped", "why": "unknown set"}
            result["sets"][name]["ran"] = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                                           "load_avg": os.getloadavg()[0], "cpu": machine()["cpu"]}
            result["sets"][name]["build"] = {"preset": args.build_preset, "iters": args.iters or None,
                                             "synth_frames": args.synth_frames}
        except Exception as e:
            traceback.print_exc(file=sys.stderr)
            result["sets"][name] = {"status": "error", "why": f"{type(e).__name__}: {e}"[:300]}
    result["total_s"] = time.perf_counter() - t_all
    result["machine"] = machine()
    text = json.dumps(result, indent=2, allow_nan=False, default=float)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from gsmap.io.atomic import atomic_write_text

    atomic_write_text(args.out, text + "\n")


if __name__ == "__main__":
    main()
