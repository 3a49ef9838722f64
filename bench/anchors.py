"""Benchmark of the anchor library (issue 5). Prints one JSON object and saves it
to bench/results/anchors.json.

    python bench/anchors.py --build             # synth + fast build if missing, bake, measure all
    python bench/anchors.py --map MAP            # measure an existing map (its drive from map.json)
    python bench/anchors.py --map MAP --no-bake --no-throughput --no-scaling   # retrieval only
    python bench/anchors.py --scaling-only       # only the retrieval-latency scaling test

Keys: depth_median_rel_err (anchor depth vs the synthetic ground-truth depth, at
anchors with offset 0, pixels finite in both), top1_recall / top5_recall (the
synthetic query sets: top-1 within 1.5 x spacing and 20 deg of the query, top-5
holding the nearest such anchor; per map under maps, pooled per preset under
presets, the headline is the worst preset; `vlad_only` the same without the
geometric re-ranking), query_global_ms / query_rerank_ms (per query, features
already extracted: VLAD + index search, and the re-ranking stage), retrieval_ms
per library size (global stage, synthetic unit descriptors, one query at a
time, one thread), anchors_per_s (render + features + files at KITTI's full
1242x375), mb_per_km, machine (with the load average at start and end).

Each synthetic map is evaluated on its drive's queries and, with
--extra-queries N (default 120), on N queries of the same scene (synthesized once with the
drive's own synth config; the first ones are the drive's queries).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from machine_info import machine  # bench/ is on sys.path when a script runs


# ----------------------------------------------------------------------------- scaling

def scaling(sizes: list[int], dim: int, n_queries: int = 200, seed: int = 0) -> dict:
    """Latency of one query against libraries of synthetic unit descriptors.

    Queries are noisy copies of library vectors (cosine ~0.9 to their source);
    recall_at_1 is against exact search. The index kind is what bake-anchors
    picks automatically for that size.
    """
    import faiss

    from gsmap.anchors import index as ix

    out: dict[str, dict] = {}
    rng = np.random.default_rng(seed)
    for n in sizes:
        X = rng.standard_normal((n, dim), dtype=np.float32)
        X /= np.linalg.norm(X, axis=1, keepdims=True)
        src = rng.choice(n, n_queries, replace=False)
        Q = X[src] + (0.5 / math.sqrt(dim)) * rng.standard_normal((n_queries, dim), dtype=np.float32)
        Q /= np.linalg.norm(Q, axis=1, keepdims=True)
        faiss.omp_set_num_threads(2)
        t0 = time.perf_counter()
        index = ix.build_index(X, "auto")
        build_s = time.perf_counter() - t0
        flat = faiss.IndexFlatIP(dim)
        flat.add(X)
        exact = flat.search(Q, 1)[1][:, 0]
        del flat
        faiss.omp_set_num_threads(1)
        for q in Q[:10]:  # warm-up
            ix.search(index, q, 5)
        times, hits = [], 0
        for q, e in zip(Q, exact):
            t0 = time.perf_counter()
            ids, _ = ix.search(index, q, 5)
            times.append((time.perf_counter() - t0) * 1000)
            hits += int(len(ids) and ids[0] == e)
        out[_size_key(n)] = {"ms": round(float(np.median(times)), 4), "p95_ms": round(float(np.percentile(times, 95)), 4),
                             "kind": ix.index_kind(index), "dim": dim, "build_s": round(build_s, 2),
                             "recall_at_1_vs_exact": round(hits / n_queries, 4)}
        print(f"scaling {n}: {out[_size_key(n)]}", file=sys.stderr, flush=True)
        del X, index
    faiss.omp_set_num_threads(os.cpu_count() or 1)
    return out


def _size_key(n: int) -> str:
    return f"{n // 1_000_000}M" if n >= 1_000_000 and n % 1_000_000 == 0 else (f"{n // 1000}k" if n % 1000 == 0 else str(n))


# ----------------------------------------------------------------------------- build what is needed

def ensure_map(work: Path, preset: str, frames: int, scale: float) -> Path:
    from gsmap.config import resolve
    from gsmap.synth import PRESETS as SYNTH, synthesize
    from gsmap.train import PRESETS as BUILD, build_map

    map_dir = work / f"map_{preset}"
    if (map_dir / "map.json").is_file():
        return map_dir
    drive = work / f"drive_{preset}"
    from gsmap.synth import DRIVE_NAME

    drive_dir = drive / DRIVE_NAME
    if not (drive_dir / "queries" / "queries.json").is_file():
        t0 = time.perf_counter()
        drive_dir = synthesize(drive, resolve(SYNTH, preset, frames=frames, scale=scale), overwrite=True)
        print(f"synth {preset}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    build_map(drive_dir, map_dir, resolve(BUILD, "fast"), overwrite=True)
    print(f"build {preset}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return map_dir


# ----------------------------------------------------------------------------- accuracy

def depth_error(lib, drive: Path) -> dict:
    from gsmap.io.exr import read_depth_exr

    rel = []
    for a in lib.anchors:
        if a.offset["lateral_m"] != 0 or a.offset["yaw_deg"] != 0:
            continue
        gt_path = drive / "gt" / "depth" / f"{a.source_frame:010d}.exr"
        if not gt_path.is_file():
            continue
        gt = read_depth_exr(gt_path)
        d = lib.depth(a.name)
        if gt.shape != d.shape:
            import cv2

            gt = cv2.resize(gt, (d.shape[1], d.shape[0]), interpolation=cv2.INTER_NEAREST)
        ok = np.isfinite(gt) & np.isfinite(d) & (gt > 0)
        rel.append(np.abs(d[ok] - gt[ok]) / gt[ok])
    if not rel:
        return {"depth_median_rel_err": None, "depth_anchors": 0}
    r = np.concatenate(rel)
    return {"depth_median_rel_err": round(float(np.median(r)), 5), "depth_p90_rel_err": round(float(np.percentile(r, 90)), 5),
            "depth_anchors": len(rel)}


def drive_label(map_dir: Path, drive: Path) -> tuple[str, str | None]:
    """('town_24f', 'town') for a map of a synthetic drive; (map folder name, None) otherwise."""
    sc = drive / "gt" / "synth_config.json"
    if sc.is_file():
        c = json.loads(sc.read_text())
        return f"{c['preset']}_{c['frames']}f", c["preset"]
    return map_dir.name, None


def extended_queries(work: Path, drive: Path, n: int) -> tuple[Path | None, str | None]:
    """A larger query set of the same synthetic scene: the drive's synth config with
    `queries=n`, synthesized once into `work`. Checked to be the same scene (identical
    mapping frames) whose first queries are the drive's own. Returns (drive folder,
    None), or (None, why not): not synthetic, or the generator now makes another scene
    from that config (a drive from an older generator version)."""
    import hashlib

    from gsmap.synth import SynthConfig, synthesize

    sc = drive / "gt" / "synth_config.json"
    if not sc.is_file():
        return None, "not a synthetic drive"
    cfg = SynthConfig.from_dict(json.loads(sc.read_text())).replace(queries=n)
    out = work / f"queries_{cfg.preset}_{cfg.frames}f_seed{cfg.seed}_scale{cfg.scale:g}_q{n}"
    ext = out / drive.name
    if not (ext / "queries" / "queries.json").is_file():
        t0 = time.perf_counter()
        ext = synthesize(out, cfg, overwrite=True, progress=False)
        print(f"synth {n} queries of {cfg.preset}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    sha = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
    for f in sorted((drive / "image_02" / "data").glob("*.png")):
        if sha(f) != sha(ext / "image_02" / "data" / f.name):
            return None, f"frame {f.name} of {ext} differs from {drive}'s: the generator makes another scene now"
    own = json.loads((drive / "queries" / "queries.json").read_text())["queries"]
    more = json.loads((ext / "queries" / "queries.json").read_text())["queries"]
    if [q["T_world_cam"] for q in own] != [q["T_world_cam"] for q in more[:len(own)]]:
        return None, f"the first queries of {ext} are not {drive}'s"
    return ext, None


def retrieval_recall(lib, queries_dir: Path, pipeline: str, spacing: float, rerank_cfg=None) -> dict:
    """Recall of VLAD alone and of VLAD + geometric re-ranking on one query set, and
    the per-query cost of each stage (query features already extracted)."""
    from gsmap.anchors.rerank import RerankConfig
    from gsmap.features import get_pipeline
    from gsmap.geometry import yaw_of
    from gsmap.io.images import read_rgb

    rerank_cfg = rerank_cfg or RerankConfig()
    qj = json.loads((queries_dir / "queries.json").read_text())
    extractor, _ = get_pipeline(pipeline, max_keypoints=lib.manifest["features"][lib.default_extractor].get("max_keypoints"))
    centres = np.array([a.centre for a in lib.anchors])
    yaws = np.array([yaw_of(a.T_world_cam) for a in lib.anchors])
    hits = {"vlad": [0, 0], "reranked": [0, 0]}
    rows, ms_global, ms_rerank, cpu_global, cpu_rerank = [], [], [], [], []
    for q in qj["queries"]:
        T = np.asarray(q["T_world_cam"], np.float64)
        f = extractor.extract(read_rgb(queries_dir / q["image"]))
        t0, c0 = time.perf_counter(), time.process_time()
        g = lib.global_descriptor(f, extractor=extractor.name)
        top_v = lib.retrieve(g, 5, extractor=extractor.name)
        t1, c1 = time.perf_counter(), time.process_time()
        top_r = lib.retrieve(g, 5, extractor=extractor.name, query_features=f, rerank=rerank_cfg)
        t2, c2 = time.perf_counter(), time.process_time()
        ms_global.append((t1 - t0) * 1000)
        ms_rerank.append((t2 - t1) * 1000)  # includes its own global search (~0.1 ms)
        cpu_global.append((c1 - c0) * 1000)  # CPU time of all threads: less sensitive to a loaded machine
        cpu_rerank.append((c2 - c1) * 1000)
        dist = np.linalg.norm(centres - T[:3, 3], axis=1)
        dyaw = np.degrees(np.abs(np.arctan2(np.sin(yaws - yaw_of(T)), np.cos(yaws - yaw_of(T)))))
        good = (dist <= 1.5 * spacing) & (dyaw <= 20.0)
        heading_ok = np.nonzero(dyaw <= 20.0)[0]
        # nearest by position; anchors at one position (the yaw variants) are
        # told apart by heading
        nearest = int(heading_ok[np.lexsort((dyaw[heading_ok], np.round(dist[heading_ok], 2)))[0]]) \
            if len(heading_ok) else -1
        row = {"query": q["name"], "nearest": lib.anchors[nearest].name if nearest >= 0 else None}
        for key, top in (("vlad", top_v), ("reranked", top_r)):
            ids = [i for i, _ in top]
            ok1, ok5 = bool(ids and good[ids[0]]), nearest in ids
            hits[key][0] += ok1
            hits[key][1] += ok5
            row[key] = {"top1": lib.anchors[ids[0]].name if ids else None,
                        "top1_dist_m": round(float(dist[ids[0]]), 2) if ids else None, "ok1": ok1, "ok5": ok5,
                        "nearest_rank": ids.index(nearest) if nearest in ids else None}
        rows.append(row)
    n = max(1, len(qj["queries"]))
    pct = lambda v, p: round(float(np.percentile(v, p)), 3) if v else None  # noqa: E731
    return {"queries": len(qj["queries"]),
            "top1_recall": round(hits["reranked"][0] / n, 4), "top5_recall": round(hits["reranked"][1] / n, 4),
            "vlad_only": {"top1_recall": round(hits["vlad"][0] / n, 4), "top5_recall": round(hits["vlad"][1] / n, 4)},
            "global_ms": pct(ms_global, 50), "global_p95_ms": pct(ms_global, 95),
            "rerank_ms": pct(ms_rerank, 50), "rerank_p95_ms": pct(ms_rerank, 95),
            "global_cpu_ms": pct(cpu_global, 50), "rerank_cpu_ms": pct(cpu_rerank, 50),
            "rerank_cpu_p95_ms": pct(cpu_rerank, 95),
            "rerank_config": {k: getattr(rerank_cfg, k) for k in rerank_cfg.__dataclass_fields__},
            "failures": [r for r in rows if not all(r["reranked"][k] for k in ("ok1", "ok5"))][:20],
            "vlad_failures": sum(not all(r["vlad"][k] for k in ("ok1", "ok5")) for r in rows)}


def throughput(map_dir: Path, lib, pipelines: tuple[str, ...], n: int = 8, full_size=(1242, 375)) -> dict:
    """Anchors per second at KITTI's full resolution: render + the features of every
    pipeline the bake extracts + the files."""
    import tempfile

    from gsmap.anchors.bake import _quantise, _write_alpha
    from gsmap.anchors.features_io import write_staged
    from gsmap.anchors.render import render_static_rgbd
    from gsmap.features import get_pipeline
    from gsmap.geometry import invert_T
    from gsmap.io.exr import write_depth_exr
    from gsmap.io.images import write_rgb
    from gsmap.io.map_store import load_map
    from gsmap.reloc.locate import scaled_intrinsics

    m = load_map(map_dir)
    cam = m.manifest["camera"]
    K = scaled_intrinsics(np.asarray(cam["K"]), (cam["width"], cam["height"]), full_size)
    extractors = [get_pipeline(p, max_keypoints=4096)[0] for p in pipelines]
    poses = [lib.anchors[i].T_world_cam for i in np.linspace(0, len(lib) - 1, n + 1).astype(int)]
    with tempfile.TemporaryDirectory() as td:
        td = Path(td)
        render_static_rgbd(m, K, invert_T(poses[0]), *full_size)  # warm-up (JIT, cache)
        t0 = time.perf_counter()
        t_render = t_feat = 0.0
        for i, T in enumerate(poses[1:]):
            a = time.perf_counter()
            rgb, depth, alpha = render_static_rgbd(m, K, invert_T(T), *full_size)
            b = time.perf_counter()
            q = _quantise(rgb)
            write_rgb(td / f"{i}.png", q)
            write_depth_exr(td / f"{i}.exr", depth)
            _write_alpha(td / f"{i}_a.png", alpha)
            c = time.perf_counter()
            for j, extractor in enumerate(extractors):
                write_staged(td / f"{i}_{j}.safetensors", extractor.extract(q))
            t_render += b - a
            t_feat += time.perf_counter() - c
        dt = time.perf_counter() - t0
    return {"anchors_per_s": round(n / dt, 3), "full_res_render_ms": round(1000 * t_render / n, 1),
            "full_res_features_ms": round(1000 * t_feat / n, 1), "full_res_size": list(full_size),
            "full_res_pipelines": list(pipelines)}


def library_size(map_dir: Path, lib) -> dict:
    root = map_dir / "anchors"
    total = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    c = np.array([np.asarray(t)[:3, 3] for t in json.loads((map_dir / "map.json").read_text())["trajectory"]])
    km = float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) / 1000.0
    by_kind = {}
    for kind in ("rgb", "depth", "alpha", "features", "index"):
        by_kind[kind] = round(sum(p.stat().st_size for p in (root / kind).rglob("*") if p.is_file()) / 1e6, 2)
    return {"mb_per_km": round(total / 1e6 / km, 1) if km > 0 else None, "library_mb": round(total / 1e6, 2),
            "path_km": round(km, 4), "anchors": len(lib), "mb_by_kind": by_kind,
            "image_size": [lib.anchors[0].width, lib.anchors[0].height]}


def accuracy(map_dir: Path, cfg, *, overwrite: bool, bake: bool, work: Path, extra_queries: int, rerank_cfg,
             also_pipelines: tuple[str, ...] = ()) -> dict:
    from gsmap.anchors.bake import bake_anchors
    from gsmap.anchors.store import AnchorLibrary

    bake_s = None
    if bake:
        t0 = time.perf_counter()
        bake_anchors(map_dir, cfg.replace(overwrite=overwrite))
        bake_s = time.perf_counter() - t0
    lib = AnchorLibrary.load(map_dir)
    spacing = float(json.loads((map_dir / "anchors" / "config.json").read_text())["spacing"])
    pipeline = lib.manifest["features"][lib.default_extractor]["pipeline"]
    drive = Path(json.loads((map_dir / "map.json").read_text())["source"]["path"])
    label, preset = drive_label(map_dir, drive)
    res = {"map": str(map_dir), "preset": preset, "spacing": spacing,
           "bake_s": round(bake_s, 1) if bake_s else None,
           "bake_anchors_per_s_map_res": round(len(lib) / bake_s, 3) if bake_s and overwrite else None}
    res.update(library_size(map_dir, lib))
    res.update(depth_error(lib, drive))
    sets, dirs = {}, {}
    if (drive / "queries" / "queries.json").is_file():
        dirs["drive"] = drive / "queries"
        sets["drive"] = retrieval_recall(lib, drive / "queries", pipeline, spacing, rerank_cfg)
        if extra_queries > sets["drive"]["queries"]:
            ext, why = extended_queries(work, drive, extra_queries)
            if ext is not None:
                dirs[f"synth_q{extra_queries}"] = ext / "queries"
                sets[f"synth_q{extra_queries}"] = retrieval_recall(lib, ext / "queries", pipeline, spacing, rerank_cfg)
            else:
                res["extra_queries_skipped"] = why
                print(f"{label}: no extra queries ({why})", file=sys.stderr, flush=True)
    if sets:
        res["query_sets"] = sets
        big_key = max(sets, key=lambda k: sets[k]["queries"])  # the extended set holds the drive's queries
        big = sets[big_key]
        for k in ("queries", "top1_recall", "top5_recall", "vlad_only", "global_ms", "rerank_ms", "rerank_p95_ms",
                  "global_cpu_ms", "rerank_cpu_ms", "rerank_cpu_p95_ms"):
            res[k] = big[k]
        # the retrieval of locate's other pipelines (the XFeat fallback retrieves with its own features)
        from gsmap.features.registry import resolve_name

        for p in also_pipelines:
            name = resolve_name(p)
            if name == pipeline or name.split("+")[0] not in lib.extractors:
                continue
            r = retrieval_recall(lib, dirs[big_key], name, spacing, rerank_cfg)
            res.setdefault("by_pipeline", {})[name] = {k: r[k] for k in ("queries", "top1_recall", "top5_recall",
                                                                         "vlad_only", "global_ms", "rerank_ms")}
    return label, res


def per_preset(per_map: dict) -> dict:
    """Recall pooled over the maps of each synthetic preset (each map's largest query set)."""
    out: dict[str, dict] = {}
    for label, r in per_map.items():
        if r.get("preset") is None or "queries" not in r:
            continue
        p = out.setdefault(r["preset"], {"maps": [], "queries": 0, "_h1": 0, "_h5": 0, "_v1": 0, "_v5": 0})
        n = r["queries"]
        p["maps"].append(label)
        p["queries"] += n
        p["_h1"] += round(r["top1_recall"] * n)
        p["_h5"] += round(r["top5_recall"] * n)
        p["_v1"] += round(r["vlad_only"]["top1_recall"] * n)
        p["_v5"] += round(r["vlad_only"]["top5_recall"] * n)
    for p in out.values():
        n = max(1, p["queries"])
        p["top1_recall"], p["top5_recall"] = round(p.pop("_h1") / n, 4), round(p.pop("_h5") / n, 4)
        p["vlad_only"] = {"top1_recall": round(p.pop("_v1") / n, 4), "top5_recall": round(p.pop("_v5") / n, 4)}
    return out


def recall_by_pipeline(per_map: dict, first: str) -> dict:
    """Worst-map recall of each pipeline's retrieval: `first` (the library's default
    index, the top-level keys) and every pipeline of the maps' `by_pipeline`."""
    from gsmap.features.registry import resolve_name

    out: dict[str, dict] = {}
    for r in per_map.values():
        rows = {resolve_name(first): r} | r.get("by_pipeline", {})
        for name, row in rows.items():
            if row.get("top1_recall") is None:
                continue
            o = out.setdefault(name, {"top1_recall": 1.0, "top5_recall": 1.0, "maps": 0})
            o["top1_recall"] = min(o["top1_recall"], row["top1_recall"])
            o["top5_recall"] = min(o["top5_recall"], row["top5_recall"])
            o["maps"] += 1
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--build", action="store_true", help="synthesize and build the maps that are missing")
    ap.add_argument("--map", type=Path, action="append", default=[], help="measure this map (repeatable)")
    ap.add_argument("--work", type=Path, default=Path(os.environ.get("GSMAP_BENCH_WORK", "/tmp/gsmap_bench_anchors")))
    ap.add_argument("--presets", default="town", help="synthetic presets to build with --build")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--scale", type=float, default=0.5)
    ap.add_argument("--anchor-preset", default="default")
    ap.add_argument("--set", action="append", default=[], help="AnchorConfig override key=value (JSON value)")
    ap.add_argument("--rerank-set", action="append", default=[], help="RerankConfig override key=value (JSON value)")
    ap.add_argument("--extra-queries", type=int, default=120,
                    help="also evaluate retrieval on this many queries of each synthetic scene (synthesized once "
                         "into --work; 0 = only the drive's own queries)")
    ap.add_argument("--sizes", default="1000,10000,100000,1000000")
    ap.add_argument("--dim", type=int, default=256, help="descriptor dims of the scaling test")
    ap.add_argument("--scaling-only", action="store_true")
    ap.add_argument("--no-scaling", action="store_true")
    ap.add_argument("--no-overwrite", action="store_true", help="reuse an existing bake")
    ap.add_argument("--no-bake", action="store_true", help="measure the libraries as they are (no bake at all)")
    ap.add_argument("--no-throughput", action="store_true", help="skip the full-resolution throughput test")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "anchors.json")
    ap.add_argument("--scaling-from", type=Path, default=None, help="take retrieval_ms from this earlier result file")
    args = ap.parse_args()
    os.environ.setdefault("GSMAP_NO_PROGRESS", "1")
    import logging

    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(name)s: %(message)s")

    from gsmap.anchors.config import PRESETS
    from gsmap.anchors.rerank import RerankConfig
    from gsmap.config import resolve

    def overrides(pairs):
        over = {}
        for kv in pairs:
            k, _, v = kv.partition("=")
            val = json.loads(v)
            over[k] = tuple(val) if isinstance(val, list) else val
        return over

    cfg = resolve(PRESETS, args.anchor_preset, **overrides(args.set))
    rerank_cfg = RerankConfig(**overrides(args.rerank_set))
    result: dict = {"config": cfg.to_dict(), "machine": machine()}
    if not args.scaling_only:
        maps = list(args.map)
        if args.build:
            args.work.mkdir(parents=True, exist_ok=True)
            maps += [ensure_map(args.work, p, args.frames, args.scale) for p in args.presets.split(",")]
        per_map = {}
        for m in maps:
            label, r = accuracy(m, cfg, overwrite=not args.no_overwrite, bake=not args.no_bake, work=args.work,
                                extra_queries=args.extra_queries, rerank_cfg=rerank_cfg,
                                also_pipelines=tuple(cfg.features[1:]))
            if not args.no_throughput:
                from gsmap.anchors.store import AnchorLibrary

                r.update(throughput(m, AnchorLibrary.load(m), tuple(cfg.features)))
            per_map[label] = r
            print(f"{label}: {json.dumps({k: v for k, v in r.items() if k != 'query_sets'})}", file=sys.stderr, flush=True)
        if per_map:
            result["maps"] = per_map
            presets = per_preset(per_map)
            result["presets"] = presets
            for k in ("depth_median_rel_err", "anchors_per_s", "mb_per_km"):
                vals = [r.get(k) for r in per_map.values() if r.get(k) is not None]
                result[k] = (min(vals) if k == "anchors_per_s" else max(vals)) if vals else None
            # headline recall: the worst preset
            for k in ("top1_recall", "top5_recall"):
                result[k] = min(p[k] for p in presets.values()) if presets else None
            result["vlad_only"] = {k: min(p["vlad_only"][k] for p in presets.values()) if presets else None
                                   for k in ("top1_recall", "top5_recall")}
            result["recall_by_pipeline"] = recall_by_pipeline(per_map, cfg.features[0])
            for k in ("global_ms", "rerank_ms", "rerank_p95_ms", "global_cpu_ms", "rerank_cpu_ms", "rerank_cpu_p95_ms"):
                vals = [r[k] for r in per_map.values() if r.get(k) is not None]
                result[f"query_{k}"] = max(vals) if vals else None
    if args.scaling_from is not None:
        prev = json.loads(args.scaling_from.read_text())
        result["retrieval_ms"], result["retrieval_detail"] = prev["retrieval_ms"], prev["retrieval_detail"]
        result["retrieval_machine"] = prev.get("retrieval_machine") or prev.get("machine")
        result["retrieval_note"] = (f"global-stage scaling numbers taken from an earlier run ({args.scaling_from.name}); "
                                    "the global stage (VLAD + faiss) is unchanged since")
    elif not args.no_scaling:
        sc = scaling([int(s) for s in args.sizes.split(",")], args.dim)
        result["retrieval_ms"] = {k: v["ms"] for k, v in sc.items()}
        result["retrieval_detail"] = sc
    result["load_avg_at_end"] = list(os.getloadavg())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from gsmap.io.atomic import atomic_write_json

    atomic_write_json(args.out, result)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
