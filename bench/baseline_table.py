"""Render bench/results/baseline.json as the comparison table in docs/benchmarks.md
(between the BASELINE markers): sfm vs single-shot vs gsmap, per query set."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from locate_table import ROOT, write_block  # bench/ is on sys.path when a script runs

START, END = "<!-- BASELINE:START -->", "<!-- BASELINE:END -->"
ORDER = ("odometry_s1", "kitti_traffic", "town", "boulevard", "highway")


def _f(v, n=2, unit=""):
    return "–" if v is None else f"{v:.{n}f}{unit}"


def table(d: dict) -> str:
    out = ["| set | method | map | median t / r | mean t | recall 10 cm,1° | failed | false pos. | s/query |",
           "|---|---|---|---|---|---|---|---|---|"]
    for name in ORDER:
        s = d.get("sets", {}).get(name)
        if not s or "methods" not in s:
            out.append(f"| {name} | {(s or {}).get('status', 'not run')} | | | | | | | |")
            continue
        maps = s.get("maps", {})
        for method, r in s["methods"].items():
            if "queries" not in r:
                out.append(f"| {name} | {method} | | {r.get('status', '')}: {r.get('why', '')} | | | | | |")
                continue
            kind = "lidar_free" if "LiDAR-free" in method else "lidar"
            m = maps.get(kind) if method != "sfm" else None
            map_txt = ("triangulated points" if m is None else
                       f"{m.get('init')} init, {_f(m.get('heldout_psnr'), 1)} dB")
            mt = r.get("median_t_cm")
            med = "all failed" if mt is None else f"{mt:.2f} cm / {r.get('median_r_deg'):.3f}°"
            out.append(f"| {name} | {method} | {map_txt} | {med} | {_f(r.get('mean_t_cm'), 2, ' cm')} | "
                       f"{100 * (r.get('recall_10cm_1deg') or 0):.0f}% | {100 * (r.get('failed_frac') or 0):.0f}% | "
                       f"{100 * (r.get('false_positive_frac') or 0):.0f}% | {_f(r.get('median_s_per_query'))} |")
    out += ["", "Maps and their geometry against ground truth (build preset per set: `fast` = the bench/locate.py "
            "--quick settings, `default` = its full run):", "",
            "| set | map | build | init | Gaussians | held-out PSNR / SSIM | render depth err (median rel.) | "
            "anchor depth err | build s |",
            "|---|---|---|---|---|---|---|---|---|"]
    for name in ORDER:
        s = d.get("sets", {}).get(name, {})
        b = s.get("build") or d.get("build") or {}
        btxt = f"{b.get('preset', '?')}" + (f", {b['iters']} steps" if b.get("iters") else "")
        for kind, m in (s.get("maps") or {}).items():
            pct = lambda v: "–" if v is None else f"{100 * v:.1f}%"  # noqa: E731
            out.append(f"| {name} | {kind.replace('_', '-')} | {btxt} | {m.get('init')} | {m.get('gaussians')} | "
                       f"{_f(m.get('heldout_psnr'), 2)} / {_f(m.get('heldout_ssim'), 3)} ({m.get('eval_set')}) | "
                       f"{pct(m.get('render_depth_vs_gt_median_rel'))} | {pct(m.get('anchor_depth_vs_gt_median_rel'))} | "
                       f"{'reused' if (m.get('build_s') or 0) < 1 else _f(m.get('build_s'), 0)} |")
    return "\n".join(out)


def main() -> None:
    src = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "bench" / "results" / "baseline.json"
    write_block(START, END, table(json.loads(src.read_text())))


if __name__ == "__main__":
    main()
