"""Render bench/results/locate.json as the markdown table in docs/benchmarks.md
(between the LOCATE markers), so the doc and the JSON cannot drift apart."""
from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER = {"town": 2.6, "boulevard": 2.9, "highway": 8.1}
START, END = "<!-- LOCATE:START -->", "<!-- LOCATE:END -->"


def _load(d: dict) -> float:
    """1-minute load average at the start (bench/machine_info.py gives the three as a list)."""
    v = d.get("machine", {}).get("load_avg_at_start", 0.0)
    return float(v[0] if isinstance(v, list) else v)


def table(d: dict) -> str:
    s = d.get("settings", {})
    out = [f"Settings: synthetic drives of {s.get('frames')} frames at scale {s.get('scale')}, maps built with "
           f"preset `{s.get('build_preset')}`" + (" (quick: 600 iterations)" if s.get("quick") else "") +
           ", default anchors (SIFT and XFeat features), `locate` preset `default` (sift+nn, then "
           "xfeat+lighterglue for a query SIFT cannot localize; render matches re-measured by NCC). "
           f"Load average at start: {_load(d):.1f}.", "",
           "| set | queries | median t (cm) | median r (°) | mean t (cm) [paper] | RMSE t (cm) | recall 10 cm,1° | "
           "failed | s/query | iters |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name in ("town", "boulevard", "highway", "kitti_traffic"):
        r = d.get(name)
        if not r:
            out.append(f"| {name} | not run | | | | | | | | |")
            continue
        def g(k, n=2):
            v = r.get(k)
            return "–" if v is None else f"{v:.{n}f}"
        paper = f" [{PAPER[name]}]" if name in PAPER else ""
        out.append(f"| {name} | {r.get('queries')} | {g('median_t_cm')} | {g('median_r_deg', 3)} | {g('mean_t_cm')}{paper} | "
                   f"{g('rmse_t_cm')} | {100 * (r.get('recall_10cm_1deg') or 0):.0f}% | {100 * (r.get('failed_frac') or 0):.0f}% | "
                   f"{g('median_s_per_query')} | {g('median_iters', 1)} |")
    out.append("")
    if "out_of_map_failed_frac" in d:
        out.append(f"Out-of-map queries (another seed's drive against the town map): "
                   f"{100 * d['out_of_map_failed_frac']:.0f}% of {d.get('out_of_map_queries')} reported `failed`. "
                   f"False positives (localized with error > 50 cm, or any out-of-map query localized) over all "
                   f"sets: {100 * d.get('false_positive_frac', 0):.1f}%.")
    per_preset = {"town": d.get("methods", {})} | d.get("methods_by_preset", {})
    if any(per_preset.values()):
        out += ["", "Per pipeline (`default` is the row above; the others run one pipeline, no fallback):", "",
                "| set | pipeline | failed | median t (cm) | mean t (cm) | median r (°) | recall 10 cm,1° | s/query |",
                "|---|---|---|---|---|---|---|---|"]
        for name, rows in per_preset.items():
            for label, r in rows.items():
                def h(k, n=2, r=r):
                    v = r.get(k)
                    return "–" if v is None else f"{v:.{n}f}"
                out.append(f"| {name} | {label} | {100 * (r.get('failed_frac') or 0):.0f}% | {h('median_t_cm')} | "
                           f"{h('mean_t_cm')} | {h('median_r_deg', 3)} | {100 * (r.get('recall_10cm_1deg') or 0):.0f}% | "
                           f"{h('median_s_per_query')} |")
    if "stage_ms" in d:
        out += ["", "Median time per stage (ms per query, all stages and iterations summed) beside the paper's "
                "Table 4 (RTX 4090: SuperPoint 10 ms and SuperGlue 30 ms per call, x25-45; render 6 ms and "
                "PnP 2 ms, x5; 1.0-1.8 s in all):", "",
                "| " + " | ".join(d["stage_ms"]) + " |", "|" + "---|" * len(d["stage_ms"]),
                "| " + " | ".join(f"{v:.0f}" for v in d["stage_ms"].values()) + " |"]
    return "\n".join(out)


def write_block(start: str, end: str, block_text: str, doc: Path = ROOT / "docs" / "benchmarks.md") -> None:
    """Replace what lies between the markers start and end in doc (both kept)."""
    text = doc.read_text()
    if start not in text or end not in text:
        raise SystemExit(f"{doc}: markers {start} / {end} not found")
    block = f"{start}\n{block_text}\n{end}"
    doc.write_text(text[: text.index(start)] + block + text[text.index(end) + len(end):])


def main() -> None:
    src = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "bench" / "results" / "locate.json"
    write_block(START, END, table(json.loads(src.read_text())))


if __name__ == "__main__":
    main()
