"""Which anchor selection defaults? Take one dense library (by default the
full lateral x yaw grid at 4 m spacing, as bench/anchors.py bakes it), then
score the sub-libraries that sparser settings select from its keyframes:
retrieval recall on the synthetic query set (issue 5's criterion) against the
number of anchors (library size).

    python bench/anchors_selection_study.py MAP [--dense-done]

Prints one JSON object (and saves bench/results/anchors_selection.json).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("map", type=Path)
    ap.add_argument("--dense-done", action="store_true", help="the dense bake exists already")
    ap.add_argument("--features", default="sift+nn")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "anchors_selection.json")
    args = ap.parse_args()

    from gsmap.anchors.bake import _trajectory, bake_anchors
    from gsmap.anchors.config import AnchorConfig
    from gsmap.anchors.index import build_index, search
    from gsmap.anchors.selection import select_anchors
    from gsmap.anchors.store import AnchorLibrary
    from gsmap.anchors.vlad import fit_codebook, vlad_raw, VladCodebook, fit_pca_whitening, apply_pca
    from gsmap.features import get_pipeline
    from gsmap.geometry import yaw_of
    from gsmap.io.images import read_rgb

    lat_grid, yaw_grid = (-1.5, 0.0, 1.5), (-10.0, 0.0, 10.0)
    if not args.dense_done:
        bake_anchors(args.map, AnchorConfig(spacing=4.0, lateral=lat_grid, yaw=yaw_grid, features=(args.features,)))
    lib = AnchorLibrary.load(args.map)
    ex = lib.default_extractor
    by_name = {a.name: i for i, a in enumerate(lib.anchors)}
    mj = json.loads((args.map / "map.json").read_text())
    T, frames = _trajectory(mj, args.map / "map.json")
    # keyframes of sparser settings are chosen among the dense library's keyframes
    have = {a.source_frame for a in lib.anchors}
    keep = [i for i, f in enumerate(frames) if f in have]
    T, frames = T[keep], [frames[i] for i in keep]
    drive = Path(mj["source"]["path"])
    qj = json.loads((drive / "queries" / "queries.json").read_text())
    extractor, _ = get_pipeline(args.features, max_keypoints=lib.manifest["features"][ex]["max_keypoints"])
    qfeat = [extractor.extract(read_rgb(drive / "queries" / q["image"])).descriptors for q in qj["queries"]]
    qT = [np.asarray(q["T_world_cam"]) for q in qj["queries"]]
    feats = {a.name: lib.features(ex, a.name).descriptors for a in lib.anchors}

    rows = []
    for spacing in (4.0, 8.0, 12.0):
        for lateral in ((0.0,), (-1.5, 0.0, 1.5)):
            for yaw in ((0.0,), (-10.0, 0.0, 10.0)):
                for k, pca in ((64, 0), (64, 128), (32, 0)):
                    if pca and (lateral, yaw) != ((-1.5, 0.0, 1.5), (-10.0, 0.0, 10.0)):
                        continue
                    if k != 64 and (lateral, yaw) != ((-1.5, 0.0, 1.5), (-10.0, 0.0, 10.0)):
                        continue
                    sel = select_anchors(T, frames, spacing=spacing, max_yaw_deg=15.0, lateral=lateral, yaw=yaw)
                    names = [a.name for a in sel if a.name in by_name]
                    if len(names) < len(sel):
                        print(f"missing {len(sel) - len(names)} anchors for spacing {spacing}", file=sys.stderr)
                    cb = fit_codebook([feats[n] for n in names], k=k)
                    V = np.stack([vlad_raw(feats[n], cb.centroids) for n in names])
                    if pca:
                        mean, proj = fit_pca_whitening(V, pca)
                        cb = VladCodebook(cb.centroids, mean, proj)
                        V = apply_pca(V, mean, proj)
                    index = build_index(V, "flat")
                    C = np.array([lib.anchors[by_name[n]].centre for n in names])
                    Y = np.array([yaw_of(lib.anchors[by_name[n]].T_world_cam) for n in names])
                    ok1 = ok5 = 0
                    d1 = []
                    for d, Tq in zip(qfeat, qT):
                        v = vlad_raw(d, cb.centroids)
                        if pca:
                            v = apply_pca(v, cb.pca_mean, cb.pca_proj)
                        ids, _ = search(index, v, 5)
                        dist = np.linalg.norm(C - Tq[:3, 3], axis=1)
                        dy = np.degrees(np.abs(np.angle(np.exp(1j * (Y - yaw_of(Tq))))))
                        good = (dist <= 1.5 * spacing) & (dy <= 20)
                        cand = np.nonzero(dy <= 20)[0]
                        nearest = cand[np.lexsort((dy[cand], np.round(dist[cand], 2)))[0]]
                        ok1 += bool(good[ids[0]])
                        ok5 += bool(nearest in ids)
                        d1.append(dist[ids[0]])
                    n = len(qfeat)
                    row = {"spacing": spacing, "lateral": list(lateral), "yaw": list(yaw), "vlad_k": k, "pca_dim": pca,
                           "anchors": len(names), "top1_recall": round(ok1 / n, 4), "top5_recall": round(ok5 / n, 4),
                           "median_top1_dist_m": round(float(np.median(d1)), 2)}
                    rows.append(row)
                    print(json.dumps(row), file=sys.stderr, flush=True)
    out = {"map": str(args.map), "queries": len(qfeat), "features": args.features, "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from gsmap.io.atomic import atomic_write_json

    atomic_write_json(args.out, out)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
