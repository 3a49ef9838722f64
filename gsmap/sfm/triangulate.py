"""`gsmap triangulate`: a sparse point map from images and known poses (no LiDAR).

As hloc builds its reference models (features -> pairs -> matches ->
triangulation with fixed poses), in gsmap conventions:

1. local features of every mapping frame (the features registry), keypoints on
   the drive's sky or dynamic masks dropped (moving cars make false points);
2. pairs from pose proximity: centres within `max_pair_dist`, optical axes
   within `max_pair_angle`, each image's `pairs_per_image` nearest;
3. matching, each match checked against the epipolar geometry of the known
   poses (Sampson distance), so no RANSAC on the essential matrix is needed;
4. tracks as connected components of the match graph (inconsistent ones dropped);
5. linear (DLT) triangulation of each track, Gauss-Newton refinement of its
   reprojection error, then, a few rounds: drop the worst observation of each
   point that reprojects worse than `max_reproj_px`, re-triangulate;
6. filtering: every observation within `max_reproj_px` and in front of its
   camera within [min_depth_m, max_depth_m], at least `min_track_length` views
   and at least half of the track's matched views, largest ray angle at least
   `min_tri_angle_deg`, position 1-sigma (1 px noise) at most `max_rel_std` of
   the distance to the nearest observing camera;
7. written as a pycolmap reconstruction (poses exactly the drive's), a coloured
   PLY, the features (hloc layout), pairs.txt, config.json and stats.json.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import invert_T, is_rigid
from gsmap.io.atomic import atomic_write_json
from gsmap.sfm.config import TriangulateConfig
from gsmap.sfm.multiview import (fundamental_from_poses, max_ray_angle, position_std, project, refine_points,
                                 reprojection_errors, sampson_distance, triangulate_dlt)

FILTER_ROUNDS = 4


def _as_drive(drive_or_path):
    from gsmap.kitti import Drive, read_drive

    if isinstance(drive_or_path, Drive):
        return drive_or_path
    return read_drive(Path(drive_or_path))


def check_drive(drive) -> None:
    """The drive must have at least 2 frames, each with a finite rigid T_world_cam."""
    if len(drive.frames) < 2:
        raise InputError(f"need at least 2 frames with poses to triangulate, got {len(drive.frames)}", drive.root)
    for f in drive.frames:
        T = None if f.T_world_cam is None else np.asarray(f.T_world_cam, dtype=np.float64)
        if T is None or T.shape != (4, 4) or not np.all(np.isfinite(T)) or not is_rigid(T, 1e-3):
            raise InputError(f"frame {f.name}: no valid camera pose (T_world_cam)", f.image_path,
                             "give the drive a trajectory (oxts, poses.txt or --poses)")
    K = np.asarray(drive.K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError("invalid camera intrinsics K", drive.root)


def _masked(f, kp: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """[N] bool: keypoints on the frame's sky or dynamic mask."""
    from gsmap.io.images import read_mask

    w, h = size
    bad = np.zeros(len(kp), bool)
    ij = np.clip(np.rint(kp).astype(int), 0, [w - 1, h - 1])
    for p in (f.sky_mask_path, f.dynamic_mask_path):
        if p is not None and Path(p).is_file():
            m = read_mask(p)
            if m.shape == (h, w):
                bad |= m[ij[:, 1], ij[:, 0]]
    return bad


def _colours(image: np.ndarray, kp: np.ndarray) -> np.ndarray:
    h, w = image.shape[:2]
    ij = np.clip(np.rint(kp).astype(int), 0, [w - 1, h - 1])
    return (np.clip(image[ij[:, 1], ij[:, 0]], 0, 1) * 255 + 0.5).astype(np.uint8)


def image_names(frames) -> list[str]:
    names = [Path(f.image_path).name for f in frames]
    if len(set(names)) != len(names):
        names = [f"{f.index:06d}_{Path(f.image_path).name}" for f in frames]
    return names


def filter_tracks(X, obs_point, obs_image, obs_uv, K, T_cam_world, cfg: TriangulateConfig):
    """Refine, drop bad observations, re-triangulate; then the final filters.

    Returns (X [N',3], obs_point, obs_image, keep_obs mask over the input observations,
    stats dict). obs_point of the output is re-indexed to 0..N'-1.
    """
    keep = np.ones(len(obs_point), bool)
    n = len(X)
    length0 = np.bincount(obs_point, minlength=n)
    stats = {"tracks_in": int(n), "observations_in": int(len(obs_point))}
    for _ in range(FILTER_ROUNDS):
        X = refine_points(X, obs_point[keep], obs_image[keep], obs_uv[keep], K, T_cam_world, iters=cfg.refine_iters)
        err = np.full(len(obs_point), -1.0)
        err[keep], _ = reprojection_errors(X, obs_point[keep], obs_image[keep], obs_uv[keep], K, T_cam_world)
        bad = keep & (err > cfg.max_reproj_px)
        if not bad.any():
            break
        # the worst observation of each point that has a bad one
        order = np.lexsort((-err, obs_point))
        first = np.ones(len(order), bool)
        first[1:] = obs_point[order][1:] != obs_point[order][:-1]
        worst = order[first]
        drop = worst[bad[worst]]
        keep[drop] = False
        changed = np.unique(obs_point[drop])
        cnt = np.bincount(obs_point[keep], minlength=n)
        redo = changed[cnt[changed] >= 2]
        if len(redo):
            sel = keep & np.isin(obs_point, redo)
            Xr = triangulate_dlt(obs_point[sel], obs_image[sel], obs_uv[sel], n, K, T_cam_world)
            X[redo] = Xr[redo]
    # final filters on the observations ...
    err = np.full(len(obs_point), np.inf)
    z = np.zeros(len(obs_point))
    err[keep], z[keep] = reprojection_errors(X, obs_point[keep], obs_image[keep], obs_uv[keep], K, T_cam_world)
    keep &= (err <= cfg.max_reproj_px) & (z >= cfg.min_depth_m) & (z <= cfg.max_depth_m)
    # ... and on the points
    cnt = np.bincount(obs_point[keep], minlength=n)
    # a point must keep the majority of its observations: dropping the worst one
    # round by round could otherwise leave two chance-consistent ones of a wrong track
    need = np.maximum(max(2, cfg.min_track_length), (length0 + 1) // 2)
    ok_pt = (cnt >= need) & np.isfinite(X).all(1)
    keep &= ok_pt[obs_point]
    n_geom = int(ok_pt.sum())
    Xs = np.nan_to_num(X)
    ang = max_ray_angle(Xs, obs_point[keep], obs_image[keep], T_cam_world)
    ok_pt &= ang >= np.radians(cfg.min_tri_angle_deg)
    n_angle = int(ok_pt.sum())
    keep &= ok_pt[obs_point]
    # depth along a forward-moving camera's axis is poorly constrained even at a fair
    # ray angle: bound the position uncertainty relative to the distance
    std = position_std(Xs, obs_point[keep], obs_image[keep], obs_uv[keep], K, T_cam_world)
    C = np.linalg.inv(T_cam_world)[:, :3, 3]
    dist = np.full(n, np.inf)
    np.minimum.at(dist, obs_point[keep], np.linalg.norm(Xs[obs_point[keep]] - C[obs_image[keep]], axis=1))
    ok_pt &= std <= cfg.max_rel_std * dist
    keep &= ok_pt[obs_point]
    stats.update({"dropped_reprojection_or_depth": n - n_geom, "dropped_small_angle": n_geom - n_angle,
                  "dropped_uncertain": n_angle - int(ok_pt.sum())})
    new_index = np.cumsum(ok_pt) - 1
    return X[ok_pt], new_index[obs_point[keep]], obs_image[keep], keep, stats


def triangulate_drive(drive, out_dir: str | Path, config: TriangulateConfig | None = None, *,
                      overwrite: bool = False, progress: Callable | None = None) -> Path:
    """Triangulate a drive (path or gsmap.kitti.Drive) with its known poses into `out_dir`.

    Writes out_dir/sparse (pycolmap reconstruction, cam_from_world = the drive's
    T_cam_world), points.ply, features/<extractor>.h5, pairs.txt, config.json and
    stats.json (see gsmap.sfm.model). Returns out_dir.
    """
    from gsmap.features import Features, get_pipeline, save_features_h5
    from gsmap.sfm.model import PLY, SPARSE, build_reconstruction, write_ply, write_reconstruction
    from gsmap.sfm.pairs import pairs_from_poses, write_pairs
    from gsmap.sfm.tracks import build_tracks

    cfg = config or TriangulateConfig()
    if cfg.step < 1:
        raise InputError(f"step must be at least 1, got {cfg.step}")
    out_dir = Path(out_dir)
    if (out_dir / SPARSE).exists() and not overwrite:
        raise InputError("already holds a triangulated model", out_dir, "pass --overwrite to replace it")
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError("output exists and is not a folder", out_dir)
    drive = _as_drive(drive)
    frames = drive.frames[:: cfg.step]
    check_drive(drive.subset(list(range(0, len(drive.frames), cfg.step))))
    K = np.asarray(drive.K, dtype=np.float64)
    W, H = int(drive.width), int(drive.height)
    names = image_names(frames)
    T_world_cam = np.array([np.asarray(f.T_world_cam, np.float64) for f in frames])
    T_cam_world = np.array([invert_T(T) for T in T_world_cam])
    bar = progress or (lambda it, **kw: it)
    timings: dict[str, float] = {}

    weights = Path(cfg.weights) if cfg.weights else None
    extractor, matcher = get_pipeline(cfg.features, weights=weights, max_keypoints=cfg.max_keypoints)
    t0 = time.perf_counter()
    feats: list[Features] = []
    colours: list[np.ndarray] = []
    masked = 0
    for f in bar(frames, desc="features"):
        image = drive.load_image(f)
        if image.shape[:2] != (H, W):
            raise InputError(f"image is {image.shape[1]}x{image.shape[0]}, the drive's camera {W}x{H}", f.image_path)
        ft = extractor.extract(image)
        if cfg.use_masks:
            bad = _masked(f, ft.keypoints, (W, H))
            masked += int(bad.sum())
            ft = ft.subset(np.flatnonzero(~bad))
        feats.append(ft)
        colours.append(_colours(image, ft.keypoints))
    timings["extract_s"] = time.perf_counter() - t0

    pairs = pairs_from_poses(T_world_cam, max_dist=cfg.max_pair_dist, max_angle_deg=cfg.max_pair_angle,
                             min_dist=cfg.min_pair_dist, per_image=cfg.pairs_per_image)
    if not pairs:
        raise InputError(f"no image pairs within {cfg.max_pair_dist} m and {cfg.max_pair_angle} deg "
                         f"(and at least {cfg.min_pair_dist} m apart)", drive.root,
                         "raise --max-pair-dist / --max-pair-angle, or use more frames")
    t0 = time.perf_counter()
    matches = []
    n_raw = n_geo = 0
    for i, j in bar(pairs, desc="matching"):
        m = matcher.match(feats[i], feats[j])
        n_raw += len(m)
        if len(m) == 0:
            continue
        F = fundamental_from_poses(K, T_cam_world[i], T_cam_world[j])
        d = sampson_distance(F, feats[i].keypoints[m.idx0].astype(np.float64),
                             feats[j].keypoints[m.idx1].astype(np.float64))
        ok = d <= cfg.epipolar_px
        n_geo += int(ok.sum())
        if ok.any():
            matches.append((i, j, m.idx0[ok], m.idx1[ok]))
    timings["match_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    obs_point, obs_image, obs_kp = build_tracks([len(ft) for ft in feats], matches)
    n_tracks = int(obs_point.max()) + 1 if len(obs_point) else 0
    obs_uv = np.zeros((len(obs_point), 2))
    for c in range(len(frames)):
        s = obs_image == c
        obs_uv[s] = feats[c].keypoints[obs_kp[s]]
    X = triangulate_dlt(obs_point, obs_image, obs_uv, n_tracks, K, T_cam_world)
    X, o_point, o_image, keep, fstats = filter_tracks(X, obs_point, obs_image, obs_uv, K, T_cam_world, cfg)
    o_kp = obs_kp[keep]
    rgb = np.zeros((len(X), 3))
    cnt = np.zeros(len(X))
    for c in range(len(frames)):
        s = o_image == c
        np.add.at(rgb, o_point[s], colours[c][o_kp[s]].astype(np.float64))
        np.add.at(cnt, o_point[s], 1.0)
    rgb = np.clip(rgb / np.maximum(cnt, 1)[:, None] + 0.5, 0, 255).astype(np.uint8)
    timings["triangulate_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    rec = build_reconstruction(K, W, H, names, T_cam_world, [ft.keypoints for ft in feats], X, rgb,
                               o_point, o_image, o_kp)
    write_reconstruction(rec, out_dir / SPARSE, binary=cfg.binary)
    write_ply(out_dir / PLY, X, rgb)
    save_features_h5(out_dir / "features" / f"{extractor.name}.h5", dict(zip(names, feats)), replace_file=True)
    write_pairs(out_dir / "pairs.txt", names, pairs)
    timings["write_s"] = time.perf_counter() - t0
    d = cfg.to_dict()
    d.update({"extractor": extractor.name, "drive": str(drive.root), "layout": drive.layout,
              "camera": drive.camera, "frames": [f.index for f in frames], "names": names})
    atomic_write_json(out_dir / "config.json", d)
    z = project(X, o_point, o_image, K, T_cam_world)[1] if len(o_point) else np.zeros(0)
    errs = np.array([p.error for p in rec.points3D.values()]) if len(X) else np.zeros(0)
    track_len = np.bincount(o_point) if len(o_point) else np.zeros(0)
    atomic_write_json(out_dir / "stats.json", {
        "images": len(frames), "pairs": len(pairs), "keypoints_masked": masked,
        "matches_raw": n_raw, "matches_epipolar": n_geo, **fstats,
        "points": int(len(X)), "observations": int(len(o_point)),
        "mean_track_length": float(track_len.mean()) if len(track_len) else 0.0,
        "mean_reproj_px": float(errs.mean()) if len(errs) else 0.0,
        "median_depth_m": float(np.median(z)) if len(z) else 0.0,
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
    })
    return out_dir

