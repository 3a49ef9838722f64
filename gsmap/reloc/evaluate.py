"""`eval`: localize a folder of queries with ground truth; metrics, report, plots.

QUERIES holds images and `poses.txt` (KITTI format, `T_world_cam`, one line per
image in sorted name order), as `gsmap synth` writes under `queries/`.
"""
from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import pose_error
from gsmap.io.atomic import atomic_write_json, atomic_write_text
from gsmap.reloc.config import LocateConfig

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
# (translation m, rotation deg) thresholds: the paper's Figure 7 and wider ones.
RECALL_THRESHOLDS = [(0.01, 1.0), (0.05, 0.5), (0.10, 1.0), (0.25, 2.0), (0.50, 5.0)]
FALSE_POSITIVE_M = 0.50
METHODS = ("gsmap", "single-shot", "sfm")


def read_kitti_poses(path: Path) -> np.ndarray:
    """KITTI odometry poses file -> [N,4,4]; one clear error on malformed lines."""
    rows = []
    for i, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            vals = [float(x) for x in line.split()]
        except ValueError:
            raise InputError(f"line {i}: not numbers", path) from None
        if len(vals) != 12 or not all(math.isfinite(v) for v in vals):
            raise InputError(f"line {i}: expected 12 finite numbers, got {len(vals)}", path)
        T = np.eye(4)
        T[:3, :4] = np.array(vals).reshape(3, 4)
        rows.append(T)
    return np.array(rows).reshape(-1, 4, 4)


def list_queries(queries_dir: Path) -> tuple[list[Path], np.ndarray]:
    """(image paths sorted by name, ground-truth T_world_cam [N,4,4])."""
    queries_dir = Path(queries_dir)
    if not queries_dir.is_dir():
        raise InputError("query folder not found", queries_dir)
    images = sorted(p for p in queries_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    poses_path = queries_dir / "poses.txt"
    if not poses_path.is_file():
        raise InputError("no poses.txt (KITTI format, one T_world_cam per image)", queries_dir)
    poses = read_kitti_poses(poses_path)
    if len(images) != len(poses):
        raise InputError(f"{len(images)} images but {len(poses)} poses", poses_path)
    if not images:
        raise InputError("no query images", queries_dir)
    return images, poses


def summarize_errors(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The paper's Table 2 statistics plus recalls; failures count as infinite error."""
    loc = [r for r in rows if r["status"] == "localized"]
    t = np.array([r["t_err_m"] for r in loc])
    r = np.array([r["r_err_deg"] for r in loc])
    n = len(rows)
    out: dict[str, Any] = {"queries": n, "localized": len(loc), "failed": n - len(loc),
                           "failed_frac": (n - len(loc)) / n if n else 0.0}
    if len(loc):
        tc = t * 100.0
        out.update({
            "median_t_cm": float(np.median(tc)), "mean_t_cm": float(np.mean(tc)),
            "rmse_t_cm": float(np.sqrt(np.mean(tc ** 2))), "std_t_cm": float(np.std(tc)),
            "min_t_cm": float(np.min(tc)), "max_t_cm": float(np.max(tc)),
            "median_r_deg": float(np.median(r)), "mean_r_deg": float(np.mean(r)),
            "rmse_r_deg": float(np.sqrt(np.mean(r ** 2))), "max_r_deg": float(np.max(r)),
        })
    for tm, rd in RECALL_THRESHOLDS:
        ok = sum(1 for x in loc if x["t_err_m"] <= tm and x["r_err_deg"] <= rd)
        out[f"recall_{int(round(tm * 100))}cm_{rd:g}deg".replace(".", "p")] = ok / n if n else 0.0
    fp = sum(1 for x in loc if x["t_err_m"] > FALSE_POSITIVE_M)
    out["false_positives"] = fp
    out["false_positive_frac"] = fp / n if n else 0.0
    times = np.array([x["time_s"] for x in rows])
    out["median_s_per_query"] = float(np.median(times)) if n else 0.0
    its = [x["iterations"] for x in loc]
    out["median_iters"] = float(np.median(its)) if its else 0.0
    stage_keys = sorted({k for x in rows for k in x["timings_ms"]})
    out["stage_ms"] = {k: float(np.median([x["timings_ms"].get(k, 0.0) for x in rows])) for k in stage_keys}
    return out


def evaluate(map_dir: Path, queries_dir: Path, out_dir: Path, *, configs: dict[str, LocateConfig],
             method: str = "gsmap", limit: int | None = None,
             progress: Callable | None = None, points_dir: Path | None = None) -> dict[str, Any]:
    """Localize every query with each named config; write metrics.json, report.md,
    per-query results and plots to `out_dir`. Returns the metrics.

    method "sfm" localizes against a triangulated model (gsmap.sfm.SfmSession):
    `points_dir`, else `map_dir` itself or `map_dir/points`."""
    from gsmap.io.images import read_rgb
    from gsmap.reloc.locate import LocateSession

    if method not in METHODS:
        raise InputError(f"unknown method '{method}'", hint=f"choose one of: {', '.join(METHODS)}")
    images, poses = list_queries(queries_dir)
    if limit:
        images, poses = images[:limit], poses[:limit]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics: dict[str, Any] = {"map": str(map_dir), "queries_dir": str(queries_dir), "method": method,
                               "methods": {}}
    all_rows: dict[str, list[dict]] = {}
    for label, cfg in configs.items():
        if method == "single-shot":
            cfg = replace(cfg, max_iters=0)
        if method == "sfm":
            from gsmap.sfm.baseline import SfmSession

            session = SfmSession(points_dir if points_dir is not None else map_dir, cfg)
        else:
            session = LocateSession(map_dir, cfg)
        rows = []
        it = progress(list(zip(images, poses)), desc=f"eval {label}") if progress else zip(images, poses)
        for img_path, T_gt in it:
            image = read_rgb(img_path)
            t0 = time.perf_counter()
            try:
                res = session.locate(image, query_name=img_path.name)
            except InputError as e:   # e.g. a query whose size does not fit the map's camera
                raise InputError(e.problem, img_path, e.hint) from None
            dt = time.perf_counter() - t0
            row = {"query": img_path.name, "status": res["status"], "reason": res.get("reason"),
                   "iterations": res.get("num_iterations", 0), "time_s": dt, "timings_ms": res["timings_ms"],
                   "T_world_cam_gt": T_gt.tolist(), "T_world_cam": res.get("T_world_cam"),
                   "inliers": res.get("inliers", 0),
                   "per_iteration": res.get("iterations", [])}
            if res["status"] == "localized":
                te, re = pose_error(np.array(res["T_world_cam"]), T_gt)
                row["t_err_m"], row["r_err_deg"] = te, math.degrees(re)
            rows.append(row)
        summary = summarize_errors(rows)
        summary["config"] = cfg.to_dict()
        summary["load_ms"] = session.load_ms
        metrics["methods"][label] = summary
        all_rows[label] = rows
        atomic_write_json(out_dir / f"results_{_safe(label)}.json", rows)
    atomic_write_text(out_dir / "report.md", render_report(metrics))
    from gsmap.reloc.plots import write_plots

    metrics["plots"] = [str(p) for p in write_plots(all_rows, metrics, out_dir)]
    atomic_write_json(out_dir / "metrics.json", metrics)
    return metrics


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in label)


def render_report(metrics: dict[str, Any]) -> str:
    """Markdown: one row per method/config, the paper's Table 2 columns + recalls + time."""
    head = ("| method | queries | failed | median t (cm) | mean t (cm) | RMSE t (cm) | median r (°) | "
            "recall 1cm,1° | recall 5cm,0.5° | recall 10cm,1° | false pos. | median s/query | median iters |")
    rule = "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"
    lines = [f"# gsmap eval: {metrics['map']}", "",
             f"queries: `{metrics['queries_dir']}`, method: `{metrics['method']}`", "", head, rule]
    for label, s in metrics["methods"].items():
        def f(k: str, fmt: str = "{:.2f}") -> str:
            return fmt.format(s[k]) if k in s else "–"
        lines.append(
            f"| {label} | {s['queries']} | {s['failed']} | {f('median_t_cm')} | {f('mean_t_cm')} | "
            f"{f('rmse_t_cm')} | {f('median_r_deg', '{:.3f}')} | {100 * s['recall_1cm_1deg']:.1f}% | "
            f"{100 * s['recall_5cm_0p5deg']:.1f}% | {100 * s['recall_10cm_1deg']:.1f}% | {s['false_positives']} | "
            f"{s['median_s_per_query']:.2f} | {s['median_iters']:.1f} |")
    lines += ["", "## Median time per stage (ms)", ""]
    for label, s in metrics["methods"].items():
        lines.append(f"- **{label}**: " + ", ".join(f"{k} {v:.0f}" for k, v in s["stage_ms"].items()))
    lines.append("")
    return "\n".join(lines)


def format_table(metrics: dict[str, Any]) -> str:
    """Plain-text summary for the terminal (demo, eval)."""
    return render_report(metrics).split("\n", 4)[-1]
