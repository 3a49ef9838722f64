"""`bake_anchors(map_dir, config) -> Path`: render the anchors of a map, extract
their local features, build the global index, write MAP/anchors/anchors.json.

Incremental and resumable: per-anchor files are written atomically and skipped
when present (unless `overwrite`, or the map or the render settings changed);
features go to per-anchor staging files first and are assembled into one HDF5
per extractor at the end, so a killed bake keeps its work; the manifest is
written last, after every file it names. A lock refuses a concurrent bake.
"""
from __future__ import annotations

import logging
import shutil
from pathlib import Path
from typing import Iterator

import numpy as np

from gsmap.anchors.config import AnchorConfig
from gsmap.anchors.features_io import list_features, read_features, read_staged, write_features_file, write_staged
from gsmap.anchors.lock import folder_lock
from gsmap.anchors.selection import AnchorPose, select_anchors
from gsmap.anchors.store import (
    MANIFEST, SCHEMA_VERSION, anchor_dir, check_name, extractor_of, file_entry, map_fingerprint,
)
from gsmap.errors import InputError
from gsmap.io.atomic import atomic_write_json, remove_stale_temps, sha256_file

log = logging.getLogger("gsmap.anchors")
STATE = ".progress.json"
STAGING = ".staging"


def _trajectory(manifest: dict, mpath: Path) -> tuple[np.ndarray, list[int]]:
    traj = manifest.get("trajectory")
    if not traj:
        raise InputError("map has no mapping trajectory (map.json 'trajectory'); anchors are placed along it", mpath,
                         hint="maps built with `gsmap build` have one")
    T = np.asarray(traj, np.float64)
    frames = manifest.get("trajectory_frames")
    if frames is None:
        used = manifest["source"]["frames_used"]
        frames = used if len(used) == len(T) else list(range(len(T)))
    if len(frames) != len(T):
        raise InputError(f"map.json has {len(T)} trajectory poses but {len(frames)} trajectory_frames", mpath)
    if not np.all(np.isfinite(T)):
        raise InputError("map.json trajectory holds NaN or inf", mpath)
    return T, [int(f) for f in frames]


def _read_json(path: Path) -> dict:
    import json

    try:
        d = json.loads(path.read_text())
        return d if isinstance(d, dict) else {}
    except (OSError, ValueError):
        return {}


def _rel(kind: str, name: str) -> str:
    return {"rgb": f"rgb/{name}.png", "depth": f"depth/{name}.exr", "alpha": f"alpha/{name}.png"}[kind]


def _quantise(rgb: np.ndarray) -> np.ndarray:
    """What the PNG holds, as float: features come from exactly this, fresh or resumed."""
    from gsmap.io.images import to_uint8

    return to_uint8(rgb).astype(np.float32) / 255.0


def _features_key(pipeline: str, cfg: AnchorConfig) -> dict:
    return {"pipeline": pipeline, "max_keypoints": int(cfg.max_keypoints)}


def bake_anchors(map_dir: str | Path, config: AnchorConfig | None = None) -> Path:
    """Bake (or complete) the anchor library of a map. Returns MAP/anchors/anchors.json."""
    from gsmap.io.map_store import load_map

    cfg = config or AnchorConfig()
    map_dir = Path(map_dir)
    map_data = load_map(map_dir)
    mpath = map_dir / "map.json"
    cam = map_data.manifest.get("camera")
    if not cam:
        raise InputError("map has no camera model (imported without one); anchors need K and image size", mpath)
    K = np.asarray(cam["K"], np.float64)
    width, height = int(cam["width"]), int(cam["height"])
    T, frames = _trajectory(map_data.manifest, mpath)
    poses = select_anchors(T, frames, spacing=cfg.spacing, max_yaw_deg=cfg.max_yaw, lateral=cfg.lateral, yaw=cfg.yaw)
    for a in poses:
        check_name(a.name)
    if cfg.descriptor != "vlad":
        raise InputError(f"unknown --descriptor {cfg.descriptor!r} (available: vlad)")
    if not cfg.features:
        raise InputError("--features needs at least one pipeline (e.g. sift+nn)")

    out = anchor_dir(map_dir)
    with folder_lock(out):
        remove_stale_temps(out)  # left by a killed bake; nobody else writes here while we hold the lock
        return _bake_locked(map_data, out, cfg, poses, K, width, height)


def _bake_locked(map_data, out: Path, cfg: AnchorConfig, poses: list[AnchorPose], K: np.ndarray,
                 width: int, height: int) -> Path:
    from gsmap import progress
    from gsmap.anchors.render import render_static_rgbd
    from gsmap.config import write_resolved
    from gsmap.features import get_pipeline
    from gsmap.geometry import invert_T
    from gsmap.io.exr import write_depth_exr
    from gsmap.io.images import read_rgb, write_mask, write_rgb

    fingerprint = map_fingerprint(map_data.manifest)
    old_manifest = _read_json(out / MANIFEST)
    state = _read_json(out / STATE)
    render_key = {"map_fingerprint": fingerprint, "with_dynamic": bool(cfg.with_dynamic),
                  "alpha_threshold": float(cfg.alpha_threshold), "width": width, "height": height,
                  "K": K.tolist()}
    rerender_all = cfg.overwrite or state.get("render") != render_key
    if state and rerender_all and not cfg.overwrite:
        log.info("map or render settings changed since the last bake: re-rendering every anchor")

    # Extractors: the requested ones, plus those an earlier bake made (kept up to date).
    from gsmap.features import resolve_name

    pipelines: dict[str, str] = {}
    for p in cfg.features:
        p = resolve_name(p)
        ex = extractor_of(p)
        if ex in pipelines and pipelines[ex] != p:
            raise InputError(f"--features names extractor {ex!r} twice ({pipelines[ex]}, {p})")
        pipelines[ex] = p
    for ex, f in (old_manifest.get("features") or {}).items():
        if isinstance(f, dict) and isinstance(f.get("pipeline"), str) and ex not in pipelines:
            pipelines[ex] = f["pipeline"]
    old_feat_state = state.get("features", {}) if not rerender_all else {}
    feat_keys = {ex: _features_key(p, cfg) for ex, p in pipelines.items()}
    redo_feats = {ex for ex in pipelines if cfg.overwrite or old_feat_state.get(ex) != feat_keys[ex]}
    # Whatever is redone is deleted first, so a bake killed half-way can never
    # mistake an old file for a new one when it resumes.
    if rerender_all:
        (out / MANIFEST).unlink(missing_ok=True)
        for kind in ("rgb", "depth", "alpha"):
            shutil.rmtree(out / kind, ignore_errors=True)
    for ex in redo_feats:
        shutil.rmtree(out / STAGING / ex, ignore_errors=True)
        (out / "features" / f"{ex}.h5").unlink(missing_ok=True)
    final_names: dict[str, set[str]] = {}
    for ex in pipelines:
        h5 = out / "features" / f"{ex}.h5"
        final_names[ex] = set()
        if h5.is_file() and ex not in redo_feats:
            recorded = ((old_manifest.get("features") or {}).get(ex) or {}).get("sha256")
            if recorded is None or recorded == sha256_file(h5):  # a corrupted file is re-extracted
                try:
                    final_names[ex] = set(list_features(h5))
                except InputError:
                    pass
            else:
                log.warning("%s does not match anchors.json: re-extracting its features", h5)

    # Record what the files on disk are about to be made with before touching them.
    atomic_write_json(out / STATE, {"render": render_key, "features": {**{k: v for k, v in old_feat_state.items()
                                                                         if k not in redo_feats}, **feat_keys}})
    write_resolved(cfg, out)

    extractors = {}
    for ex, p in pipelines.items():
        extractor, _matcher = get_pipeline(p, max_keypoints=cfg.max_keypoints)
        extractors[ex] = extractor

    counts = {"rendered": 0, "extracted": 0}

    def finish(a: AnchorPose, files: dict, rendered: tuple | None) -> None:
        """Files and features of one anchor (a worker thread: overlaps the next render)."""
        rgb_q = None
        if rendered is not None:
            rgb_q, depth, alpha = rendered
            write_rgb(files["rgb"], rgb_q)
            write_depth_exr(files["depth"], depth)
            _write_alpha(files["alpha"], alpha)
        for ex, extractor in extractors.items():
            staged = out / STAGING / ex / f"{a.name}.safetensors"
            if a.name in final_names[ex] or staged.is_file():
                continue
            if rgb_q is None:
                rgb_q = read_rgb(files["rgb"])
            write_staged(staged, extractor.extract(rgb_q))
            counts["extracted"] += 1

    # One worker: the extractors are not shared between threads, and at most
    # two anchors are in memory. A failure (or kill) leaves only whole files.
    from concurrent.futures import ThreadPoolExecutor

    with progress.bar(total=len(poses), desc="bake anchors", unit="anchor") as pbar, \
            ThreadPoolExecutor(max_workers=1) as pool:
        pending = None
        for a in poses:
            files = {k: out / _rel(k, a.name) for k in ("rgb", "depth", "alpha")}
            rendered = None
            if rerender_all or not all(f.is_file() for f in files.values()):
                rgb, depth, alpha = render_static_rgbd(
                    map_data, K, invert_T(a.T_world_cam), width, height,
                    with_dynamic_frame=a.source_frame if cfg.with_dynamic else None,
                    alpha_threshold=cfg.alpha_threshold, backend=cfg.backend)
                rendered = (_quantise(rgb), depth, alpha)
                counts["rendered"] += 1
                for ex in pipelines:  # features of a re-rendered anchor are stale
                    final_names[ex].discard(a.name)
                    (out / STAGING / ex / f"{a.name}.safetensors").unlink(missing_ok=True)
            if pending is not None:
                pending.result()
                pbar.update(1)
            pending = pool.submit(finish, a, files, rendered)
        if pending is not None:
            pending.result()
            pbar.update(1)
    rendered, extracted = counts["rendered"], counts["extracted"]
    log.info("rendered %d anchors, extracted %d feature sets (%d anchors in all)", rendered, extracted, len(poses))

    names = [a.name for a in poses]
    feature_entries = {}
    for ex in pipelines:
        h5 = out / "features" / f"{ex}.h5"
        have_all = final_names[ex] == set(names)
        if not have_all:
            write_features_file(h5, _gather(out, ex, names, final_names[ex], h5))
        feature_entries[ex] = {"pipeline": pipelines[ex], "max_keypoints": int(cfg.max_keypoints),
                               "count": len(names), **file_entry(out, f"features/{ex}.h5")}
    index_entries = _build_indexes(out, cfg, names, pipelines, feature_entries, old_manifest)

    anchors = []
    for a in progress.bar(poses, desc="hash files", unit="anchor"):
        anchors.append({
            "name": a.name, "T_world_cam": a.T_world_cam.tolist(), "K": K.tolist(), "width": width,
            "height": height, "source_frame": a.source_frame,
            "offset": {"lateral_m": a.lateral_m, "yaw_deg": a.yaw_deg},
            "files": {k: file_entry(out, _rel(k, a.name)) for k in ("rgb", "depth", "alpha")},
        })
    first_ex = extractor_of(resolve_name(cfg.features[0]))
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "gsmap_version": _version(),
        "map": {"fingerprint": fingerprint, "source_path": str(map_data.manifest["source"]["path"])},
        "camera": {"K": K.tolist(), "width": width, "height": height},
        "selection": {"spacing": cfg.spacing, "max_yaw_deg": cfg.max_yaw, "lateral_m": list(cfg.lateral),
                      "yaw_deg": list(cfg.yaw), "with_dynamic": bool(cfg.with_dynamic),
                      "alpha_threshold": cfg.alpha_threshold},
        "anchors": anchors,
        "features": feature_entries,
        "index": index_entries,
        "default_extractor": first_ex,
        "default_descriptor": f"{cfg.descriptor}-{first_ex}",
    }
    from gsmap.io.schema import validate

    validate(manifest, "anchors", out / MANIFEST)
    atomic_write_json(out / MANIFEST, manifest)
    _remove_stale(out, set(names), set(pipelines), set(index_entries))
    return out / MANIFEST


def _version() -> str:
    import gsmap

    return gsmap.__version__


def _write_alpha(path: Path, alpha: np.ndarray) -> None:
    import cv2

    from gsmap.io.atomic import atomic_path

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), (np.clip(alpha, 0, 1) * 255 + 0.5).astype(np.uint8)):
            raise OSError(f"could not write {path}")


def _gather(out: Path, ex: str, names: list[str], in_final: set[str], h5: Path) -> Iterator[tuple[str, object]]:
    """(name, Features) of every anchor, in order: staged first, else from the current HDF5."""
    for n in names:
        staged = out / STAGING / ex / f"{n}.safetensors"
        if staged.is_file():
            yield n, read_staged(staged)
        elif n in in_final:
            yield n, read_features(h5, n)
        else:  # cannot happen after the loop above; refuse rather than write a partial file
            raise RuntimeError(f"features of anchor {n} ({ex}) missing")


def _build_indexes(out: Path, cfg: AnchorConfig, names: list[str], pipelines: dict[str, str],
                   feature_entries: dict, old_manifest: dict) -> dict:
    """One VLAD index per extractor (the query's extractor picks its index)."""
    from gsmap.anchors import index as ix
    from gsmap.anchors.vlad import VladCodebook, apply_pca, fit_codebook, fit_pca_whitening, vlad_raw
    from safetensors.numpy import save

    from gsmap.io.atomic import atomic_write_bytes

    entries = {}
    for ex in pipelines:
        key = f"{cfg.descriptor}-{ex}"
        settings = {"extractor": ex, "features_sha256": feature_entries[ex]["sha256"], "codebook_size": cfg.vlad_k,
                    "pca_dim": cfg.pca_dim, "kind_requested": cfg.index}
        old = (old_manifest.get("index") or {}).get(key)
        vec_rel, faiss_rel = f"index/{key}.safetensors", f"index/{key}.faiss"
        if (not cfg.overwrite and isinstance(old, dict) and old.get("settings") == settings
                and old.get("count") == len(names) and _files_ok(out, old)):
            entries[key] = old
            continue
        h5 = out / "features" / f"{ex}.h5"
        rng = np.random.default_rng(0)
        per = max(16, 200_000 // max(1, len(names)))
        sample = []
        for n in names:  # bounded sample for the codebook, streamed from the HDF5
            d = read_features(h5, n).descriptors
            sample.append(d[rng.choice(len(d), per, replace=False)] if len(d) > per else d)
        if not any(len(s) for s in sample):
            raise InputError(f"no {ex} keypoints in any anchor render; cannot build a VLAD index", h5,
                             hint="is the map empty or the camera looking at nothing?")
        cb = fit_codebook(sample, cfg.vlad_k)
        raw = np.stack([vlad_raw(read_features(h5, n).descriptors, cb.centroids) for n in names])
        if cfg.pca_dim > 0 and len(names) > 2:
            cb = VladCodebook(cb.centroids, *fit_pca_whitening(raw, cfg.pca_dim))
            nz = np.any(raw != 0, axis=1)
            vecs = np.zeros((len(raw), cb.dim), np.float32)
            vecs[nz] = apply_pca(raw[nz], cb.pca_mean, cb.pca_proj)
        else:
            vecs = raw
        tensors = {"descriptors": np.ascontiguousarray(vecs, np.float32), **cb.tensors()}
        atomic_write_bytes(out / vec_rel, save(tensors, metadata={"extractor": ex, "descriptor": cfg.descriptor}))
        faiss_index = ix.build_index(vecs, cfg.index)
        ix.write_index(faiss_index, out / faiss_rel)
        entries[key] = {
            "type": cfg.descriptor, "extractor": ex, "dim": int(vecs.shape[1]), "count": len(names),
            "kind": ix.index_kind(faiss_index), "codebook_size": int(cb.centroids.shape[0]),
            "pca_dim": int(cb.dim if cb.pca_proj is not None else 0), "settings": settings,
            "files": {"vectors": file_entry(out, vec_rel), "faiss": file_entry(out, faiss_rel)},
        }
    return entries


def _files_ok(out: Path, entry: dict) -> bool:
    try:
        return all((out / f["path"]).is_file() and sha256_file(out / f["path"]) == f["sha256"]
                   for f in entry["files"].values())
    except (KeyError, TypeError, OSError):
        return False


def _remove_stale(out: Path, names: set[str], extractors: set[str], indexes: set[str]) -> None:
    """Files of anchors, extractors and indexes the new manifest no longer names; the staging area."""
    for kind, sfx in (("rgb", ".png"), ("depth", ".exr"), ("alpha", ".png")):
        d = out / kind
        if d.is_dir():
            for f in d.glob(f"*{sfx}"):
                if f.stem not in names and f.is_file() and not f.name.startswith("."):
                    f.unlink()
    for f in (out / "features").glob("*.h5"):
        if f.stem not in extractors:
            f.unlink()
    for f in (out / "index").glob("*"):
        if f.is_file() and f.suffix in (".faiss", ".safetensors") and f.stem not in indexes:
            f.unlink()
    shutil.rmtree(out / STAGING, ignore_errors=True)
