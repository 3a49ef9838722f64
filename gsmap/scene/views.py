"""`gsmap render`: look at a map from a drive frame, a pose file, or along a
short fly-through of its trajectory. Writes RGB PNG, depth EXR (+inf where
empty) and a colourised depth PNG, and alpha PNG."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from gsmap.errors import InputError
from gsmap.geometry import interpolate_T, is_rigid


def read_pose_file(path: str | Path) -> np.ndarray:
    """A T_world_cam: 16 numbers (4x4 row-major) or 12 (3x4, KITTI), or JSON {"T_world_cam": [[...]]}."""
    import json

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise InputError(f"cannot read pose file ({e.strerror})", path) from None
    try:
        obj = json.loads(text)
        vals = np.asarray(obj["T_world_cam"] if isinstance(obj, dict) else obj, dtype=np.float64).reshape(-1)
    except (ValueError, KeyError, TypeError):
        try:
            vals = np.array([float(x) for x in text.replace(",", " ").split()])
        except ValueError:
            raise InputError("pose file must hold 12 or 16 numbers (T_world_cam) or JSON with T_world_cam", path) from None
    if vals.size == 12:
        vals = np.concatenate([vals, [0, 0, 0, 1]])
    if vals.size != 16:
        raise InputError(f"pose file holds {vals.size} numbers, expected 12 (3x4) or 16 (4x4)", path)
    T = vals.reshape(4, 4)
    if not is_rigid(T, tol=1e-3):
        raise InputError("pose is not a rigid transform (rotation not orthonormal or non-finite)", path)
    return T


def _camera(manifest: dict, scale: float) -> tuple[np.ndarray, int, int]:
    from gsmap.train.data import scale_K

    cam = manifest.get("camera")
    if not cam:
        raise InputError("map has no camera model; pass a pose and the map needs a camera", hint="rebuild with gsmap build")
    W, H = int(round(cam["width"] * scale)), int(round(cam["height"] * scale))
    return scale_K(np.asarray(cam["K"], dtype=np.float64), W / cam["width"]), W, H


def _write_outputs(out: Path, r) -> list[Path]:
    from gsmap.io.exr import write_depth_exr
    from gsmap.io.images import write_mask, write_rgb
    from gsmap.train.previews import colourise_depth

    rgb = r.rgb.clamp(0, 1).numpy()
    alpha = r.alpha.numpy()
    depth = np.where(alpha > 0, r.depth.numpy(), np.inf).astype(np.float32)
    stem = out.with_suffix("")
    paths = [write_rgb(out, rgb)]
    paths.append(write_depth_exr(Path(f"{stem}_depth.exr"), depth))
    paths.append(write_rgb(Path(f"{stem}_depth.png"), colourise_depth(np.where(np.isfinite(depth), depth, 0), alpha)))
    from gsmap.io.atomic import atomic_path
    import cv2

    with atomic_path(Path(f"{stem}_alpha.png")) as tmp:
        cv2.imwrite(str(tmp), (np.clip(alpha, 0, 1) * 255 + 0.5).astype(np.uint8))
    paths.append(Path(f"{stem}_alpha.png"))
    return paths


def render_views(map_dir: str | Path, out: str | Path, *, frame: int | None = None, pose: str | Path | None = None,
                 time: float | None = None, static: bool = False, path: int | None = None, scale: float | None = None,
                 backend: str = "auto") -> list[Path]:
    """Render a map. Exactly one of `frame` (a drive frame index the map knows),
    `pose` (a T_world_cam file) or `path` (N views along the trajectory) — with
    `path`, `frame` optionally picks where the fly-along starts. `time` is a
    (fractional) frame index for the dynamic nodes (default: the frame's own;
    static when rendering a pose without a time). `scale` defaults to the map's
    training scale. Returns the written files. `out` is a .png path (single
    view) or a folder (fly-along)."""
    from gsmap.io.map_store import load_map
    from gsmap.scene.graph import SceneGraph

    if (frame is None) == (pose is None) and path is None:
        raise InputError("give exactly one of --frame or --pose (or --path N)")
    if pose is not None and path is not None:
        raise InputError("--path renders along the map's trajectory; it does not take --pose")
    m = load_map(map_dir)
    man = m.manifest
    cam = man.get("camera") or {}
    s = float(scale if scale is not None else (cam.get("train_scale") or man.get("config", {}).get("scale") or 1.0))
    K, W, H = _camera(man, s)
    graph = SceneGraph.from_map(m)
    if backend == "auto":
        backend = "cuda" if torch.cuda.is_available() else "cpu"
    traj = man.get("trajectory") or []
    tframes = man.get("trajectory_frames") or man["source"]["frames_used"]
    poses = {int(f): np.asarray(T, dtype=np.float64) for f, T in zip(tframes, traj)}
    out = Path(out)

    def pose_of(fi: float) -> np.ndarray:
        ks = sorted(poses)
        if not ks:
            raise InputError("map has no trajectory to take frame poses from", Path(map_dir) / "map.json")
        if fi in poses:
            return poses[int(fi)]
        if fi < ks[0] or fi > ks[-1]:
            raise InputError(f"frame {fi:g} is outside the map's frames {ks[0]}..{ks[-1]}", Path(map_dir) / "map.json")
        j = int(np.searchsorted(ks, fi))
        a = (fi - ks[j - 1]) / (ks[j] - ks[j - 1])
        return interpolate_T(poses[ks[j - 1]], poses[ks[j]], float(a))

    with torch.no_grad():
        if path is not None:
            if path < 1:
                raise InputError("--path needs at least 1 view")
            ks = sorted(poses)
            f0 = float(frame) if frame is not None else float(ks[0])
            ts = np.linspace(f0, float(ks[-1]), path)
            written = []
            out.mkdir(parents=True, exist_ok=True)
            for k, ti in enumerate(ts):
                r = graph.render(pose_of(float(ti)), K, W, H, t=None if static else float(ti), static=static,
                                 backend=backend)
                from gsmap.io.images import write_rgb

                written.append(write_rgb(out / f"path_{k:04d}.png", r.rgb.clamp(0, 1).numpy()))
            return written
        if frame is not None:
            T = pose_of(float(frame))
            t = float(frame) if time is None else float(time)
        else:
            T = read_pose_file(pose)
            t = time
        if out.suffix.lower() != ".png":
            out = out / "render.png" if out.suffix == "" else out
        r = graph.render(T, K, W, H, t=None if static else t, static=static or t is None, backend=backend)
        return _write_outputs(out, r)
