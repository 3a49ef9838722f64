"""`locate --sequence`: a folder of images in order, tracking with the previous
pose as a retrieval prior, global retrieval again when tracking fails; the
trajectory written in KITTI and TUM formats (evo reads both)."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import rotmat_to_quat
from gsmap.io.atomic import atomic_write_json, atomic_write_text
from gsmap.reloc.config import LocateConfig

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def format_kitti_line(T: np.ndarray) -> str:
    return " ".join(f"{v:.9e}" for v in np.asarray(T)[:3, :4].reshape(-1))


def format_tum_line(t: float, T: np.ndarray) -> str:
    q = rotmat_to_quat(np.asarray(T)[:3, :3])          # w, x, y, z
    x, y, z = np.asarray(T)[:3, 3]
    return f"{t:.6f} {x:.9f} {y:.9f} {z:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f} {q[0]:.9f}"


def locate_sequence(map_dir: Path, images_dir: Path, out_dir: Path, config: LocateConfig, *,
                    K: np.ndarray | None = None, track_radius_m: float = 8.0, fps: float = 10.0,
                    progress: Callable | None = None) -> dict[str, Path]:
    """Localize every image of `images_dir` in name order. Returns written files."""
    from gsmap.io.images import read_rgb
    from gsmap.reloc.locate import LocateSession

    images = sorted(p for p in Path(images_dir).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not images:
        raise InputError("no images (png/jpg) in the sequence folder", images_dir)
    session = LocateSession(map_dir, config)
    results: list[dict[str, Any]] = []
    prev: np.ndarray | None = None
    for i, p in enumerate(progress(images, desc="locate") if progress else images):
        try:
            img = read_rgb(p)
            res = None
            if prev is not None:
                res = session.locate(img, K=K, prior_xyz=prev[:3, 3], prior_radius=track_radius_m, query_name=p.name)
                res["mode"] = "tracking"
            if res is None or res["status"] != "localized":
                res = session.locate(img, K=K, query_name=p.name)
                res["mode"] = "global"
        except InputError as e:
            # One bad frame (unreadable, truncated, another camera's size) must not end a
            # drive's stream: it is a failed frame, named, and tracking starts over.
            res = {"query": p.name, "status": "failed", "reason": f"{p}: {e.problem}", "T_world_cam": None,
                   "mode": "skipped", "num_iterations": 0, "timings_ms": {}}
        res["timestamp"] = i / fps
        results.append(res)
        prev = np.array(res["T_world_cam"]) if res["status"] == "localized" else None
    out_dir = Path(out_dir)
    kitti = [format_kitti_line(np.array(r["T_world_cam"])) for r in results if r["status"] == "localized"]
    tum = [format_tum_line(r["timestamp"], np.array(r["T_world_cam"])) for r in results if r["status"] == "localized"]
    files = {
        "kitti": atomic_write_text(out_dir / "trajectory_kitti.txt", "\n".join(kitti) + ("\n" if kitti else "")),
        "tum": atomic_write_text(out_dir / "trajectory_tum.txt", "\n".join(tum) + ("\n" if tum else "")),
        "results": atomic_write_json(out_dir / "sequence_results.json", results),
    }
    return files
