"""Feature pipelines on the real KITTI traffic drive: match -> lift with LiDAR depth -> PnP.

For each pair (anchor frame i, query frame j, 1-8 frames apart) the anchor's
depth is its own Velodyne scan projected into camera 2 (sparse, z-buffered);
anchor keypoints are lifted with gsmap.reloc.lifting, matched to the query and
the query pose solved with gsmap.reloc.pnp; errors against the drive's poses.
Per pipeline: median / mean translation and rotation error, failures, inliers,
and the time per query (extract the query, match, lift + PnP; anchor features
count as cached, as in `locate`).

    .venv/bin/python bench/features.py [--pairs 24] [--pipelines sift+nn,xfeat+lighterglue] [--scale 1.0 0.5]

Prints one JSON object and writes bench/results/features.json.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gsmap.features import available_pipelines, get_pipeline  # noqa: E402
from gsmap.geometry import invert_T, pose_error  # noqa: E402
from gsmap.io.atomic import atomic_write_json  # noqa: E402
from gsmap.io.images import read_rgb  # noqa: E402
from gsmap.kitti import read_drive, read_velodyne_bin  # noqa: E402
from gsmap.reloc.lifting import lift_keypoints  # noqa: E402
from gsmap.reloc.pnp import estimate_pose_pnp  # noqa: E402

DRIVE = ROOT / ".." / "shared" / "data" / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_traffic_sync"


def scale_K(K: np.ndarray, s: float) -> np.ndarray:
    """Intrinsics of the image resized by s (pixel centres at integers: u' = (u + .5) s - .5)."""
    K2 = K.copy()
    K2[0, 0] *= s
    K2[1, 1] *= s
    K2[0, 2] = (K[0, 2] + 0.5) * s - 0.5
    K2[1, 2] = (K[1, 2] + 0.5) * s - 0.5
    return K2


def lidar_depth(frame, K: np.ndarray, w: int, h: int) -> np.ndarray:
    """Sparse z-depth [h,w] of the frame's own scan in its camera (+inf where no point)."""
    pts = read_velodyne_bin(frame.lidar_path)[:, :3]
    T_cam_lidar = invert_T(frame.T_world_cam) @ frame.T_world_lidar
    pc = pts @ T_cam_lidar[:3, :3].T + T_cam_lidar[:3, 3]
    pc = pc[pc[:, 2] > 1.0]
    uv = pc[:, :2] / pc[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
    ui, vi = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    ok = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    depth = np.full(h * w, np.inf)
    np.minimum.at(depth, vi[ok] * w + ui[ok], pc[ok, 2])
    return depth.reshape(h, w).astype(np.float32)


def make_pairs(n_frames: int, n_pairs: int) -> list[tuple[int, int]]:
    pairs = []
    p = 0
    while len(pairs) < n_pairs:
        k = 1 + p % 8
        i = (7 * p) % (n_frames - k)
        if (i, i + k) not in pairs:
            pairs.append((i, i + k))
        p += 1
    return pairs


def run_pipeline(name, drive, pairs, scale, max_error_px, depth_scale=1.0):
    ex, matcher = get_pipeline(name)
    w, h = int(round(drive.width * scale)), int(round(drive.height * scale))
    K = scale_K(drive.K, scale) if scale != 1.0 else drive.K
    images: dict[int, np.ndarray] = {}

    def image(i):
        if i not in images:
            im = read_rgb(drive.frames[i].image_path)
            images[i] = cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) if scale != 1.0 else im
        return images[i]

    feats, depths = {}, {}
    ex.extract(image(pairs[0][0]))     # warm-up (lazy init, allocator)
    rows = []
    for i, j in pairs:
        if i not in feats:
            feats[i] = ex.extract(image(i))
        if i not in depths:
            depths[i] = lidar_depth(drive.frames[i], K, w, h) * depth_scale
        t0 = time.perf_counter()
        fq = ex.extract(image(j))
        t1 = time.perf_counter()
        m = matcher.match(feats[i], fq)
        t2 = time.perf_counter()
        p3, valid = lift_keypoints(feats[i].keypoints[m.idx0], depths[i], K, drive.frames[i].T_world_cam)
        res = estimate_pose_pnp(fq.keypoints[m.idx1][valid], p3[valid], K, w, h, max_error_px=max_error_px)
        t3 = time.perf_counter()
        row = {"anchor": i, "query": j, "matches": len(m), "lifted": int(valid.sum()), "inliers": res.num_inliers,
               "success": res.success, "reason": res.reason,
               "extract_ms": 1e3 * (t1 - t0), "match_ms": 1e3 * (t2 - t1), "pnp_ms": 1e3 * (t3 - t2)}
        if res.success:
            dt, dr = pose_error(invert_T(res.T_cam_world), drive.frames[j].T_world_cam)
            row.update(t_cm=100 * dt, r_deg=float(np.degrees(dr)))
        rows.append(row)
        print(f"  {name} {i:2d}->{j:2d} matches {len(m):4d} lifted {int(valid.sum()):4d} inliers {res.num_inliers:4d} "
              f"{'t %.2f cm r %.3f deg' % (row['t_cm'], row['r_deg']) if res.success else 'FAILED ' + str(res.reason)}"
              f"  ({row['extract_ms']:.0f}+{row['match_ms']:.0f}+{row['pnp_ms']:.0f} ms)", file=sys.stderr)
    ok = [r for r in rows if r["success"]]
    t = np.array([r["t_cm"] for r in ok]) if ok else np.array([np.inf])
    r = np.array([r["r_deg"] for r in ok]) if ok else np.array([np.inf])

    def med(k):
        return float(np.median([x[k] for x in rows]))

    return {
        "pipeline": name, "scale": scale, "image_size": [w, h], "pairs": len(rows), "depth_scale": depth_scale,
        "extractor": getattr(ex, "config", {}), "matcher": getattr(matcher, "config", {}),
        "median_t_cm": float(np.median(t)), "median_r_deg": float(np.median(r)),
        "mean_t_cm": float(np.mean(t)), "p90_t_cm": float(np.percentile(t, 90)), "max_t_cm": float(np.max(t)),
        "failed": len(rows) - len(ok),
        "median_keypoints": float(np.median([len(f) for f in feats.values()])),
        "median_matches": med("matches"), "median_lifted": med("lifted"), "median_inliers": med("inliers"),
        "median_extract_ms": med("extract_ms"), "median_match_ms": med("match_ms"), "median_pnp_ms": med("pnp_ms"),
        "median_query_s": float(np.median([(x["extract_ms"] + x["match_ms"] + x["pnp_ms"]) / 1e3 for x in rows])),
        "rows": rows,
    }


def time_pipeline(name, drive, scale, reps=3, pair=(10, 13)):
    """min-of-reps wall time of extract and match on one pair: robust to other jobs on shared cores."""
    ex, matcher = get_pipeline(name)
    w, h = int(round(drive.width * scale)), int(round(drive.height * scale))
    ims = []
    for i in pair:
        im = read_rgb(drive.frames[i].image_path)
        ims.append(cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) if scale != 1.0 else im)
    f0 = ex.extract(ims[0])
    te, tm = [], []
    for _ in range(reps):
        t0 = time.perf_counter()
        f1 = ex.extract(ims[1])
        t1 = time.perf_counter()
        matcher.match(f0, f1)
        t2 = time.perf_counter()
        te.append(t1 - t0)
        tm.append(t2 - t1)
    return {"pipeline": name, "scale": scale, "image_size": [w, h], "keypoints": len(f1),
            "extract_ms_min": 1e3 * min(te), "match_ms_min": 1e3 * min(tm),
            "extract_ms_median": 1e3 * float(np.median(te)), "match_ms_median": 1e3 * float(np.median(tm)),
            "loadavg_1min": os.getloadavg()[0]}


def machine() -> dict:
    import torch

    return {"platform": platform.platform(), "python": platform.python_version(), "cpu_count": os.cpu_count(),
            "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "cuda": torch.cuda.is_available(), "loadavg_at_end": os.getloadavg(),
            "cpu": next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), "?")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", type=int, default=24)
    ap.add_argument("--limit", default="xfeat+lighterglue:12,aliked+lightglue:12,disk+lightglue:6",
                    help="fewer pairs for slow pipelines (name:n,...), to keep the run to minutes on 2 shared cores")
    ap.add_argument("--pipelines", default="sift+nn,orb+bf,xfeat+mnn,xfeat+lighterglue,aliked+lightglue,disk+lightglue")
    ap.add_argument("--scale", type=float, nargs="+", default=[1.0, 0.5])
    ap.add_argument("--max-error-px", type=float, default=3.0)
    ap.add_argument("--depth-scale", type=float, default=1.0,
                    help="multiply the LiDAR depth (diagnostic: 0.97 removes the ~3%% scale disagreement "
                         "between this drive's LiDAR depth and its poses)")
    ap.add_argument("--timing-only", action="store_true",
                    help="only time extract + match (min of 3) and merge them into --out under 'timing'")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "features.json")
    args = ap.parse_args()
    if not DRIVE.is_dir():
        print(json.dumps({"skipped": f"{DRIVE} not found"}))
        return
    drive = read_drive(DRIVE)
    if args.timing_only:
        timing = [time_pipeline(n, drive, s) for s in args.scale for n in args.pipelines.split(",")]
        out = json.loads(args.out.read_text()) if args.out.is_file() else {"bench": "features"}
        out["timing"] = timing
        out["timing_machine"] = machine()
        atomic_write_json(args.out, out)
        print(json.dumps({"timing": timing, "machine": out["timing_machine"]}, indent=1))
        return
    pairs = make_pairs(len(drive), args.pairs)
    limit = {k: int(v) for k, v in (x.split(":") for x in args.limit.split(",") if x)}
    old = json.loads(args.out.read_text()) if args.out.is_file() else {}
    results = []
    for scale in args.scale:
        for name in args.pipelines.split(","):
            if name not in available_pipelines():
                raise SystemExit(f"unknown pipeline {name}")
            print(f"[{name} @ {scale}]", file=sys.stderr)
            results.append(run_pipeline(name, drive, pairs[: limit.get(name, len(pairs))], scale,
                                        args.max_error_px, args.depth_scale))
            # keep earlier results of other (pipeline, scale, depth_scale) runs in the same file
            key = lambda r: (r["pipeline"], r["scale"], r.get("depth_scale", 1.0))  # noqa: E731
            mine = {key(r) for r in results}
            merged = [r for r in old.get("details", []) if key(r) not in mine] + results
            summary = [{k: v for k, v in r.items() if k != "rows"} for r in merged]
            out = {"bench": "features", "drive": "kitti_raw/2011_09_26/2011_09_26_drive_traffic_sync",
                   "anchor_depth": "own Velodyne scan, projected, z-buffered (sparse)",
                   "pairs": pairs, "max_error_px": args.max_error_px, "summary": summary, "details": merged,
                   "machine": machine()}
            if "timing" in old:
                out["timing"], out["timing_machine"] = old["timing"], old.get("timing_machine")
            atomic_write_json(args.out, out)     # after every pipeline: a long run keeps what it measured
    print(json.dumps({"summary": summary, "machine": out["machine"]}, indent=1))


if __name__ == "__main__":
    main()
