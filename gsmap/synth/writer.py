"""Small writers for the KITTI raw files (all atomic)."""
from __future__ import annotations

from datetime import datetime, timedelta
from pathlib import Path

import cv2
import numpy as np

from gsmap.io.atomic import atomic_path, atomic_write_bytes, atomic_write_text

START = datetime(2011, 9, 26, 13, 2, 25)


def timestamp_line(t: float) -> str:
    """KITTI style 'YYYY-MM-DD HH:MM:SS.nnnnnnnnn' for t seconds after START."""
    whole = int(np.floor(t))
    ns = int(round((t - whole) * 1e9))
    if ns >= 1_000_000_000:
        whole, ns = whole + 1, ns - 1_000_000_000
    return (START + timedelta(seconds=whole)).strftime("%Y-%m-%d %H:%M:%S") + f".{ns:09d}"


def write_timestamps(path: Path, times: np.ndarray) -> None:
    atomic_write_text(path, "".join(timestamp_line(t) + "\n" for t in times))


def poses_text(T: np.ndarray) -> str:
    """KITTI odometry format: row-major 3x4 per line."""
    return "".join(" ".join(f"{v:.12e}" for v in Ti[:3, :4].ravel()) + "\n" for Ti in T)


def write_velodyne_bin(path: Path, points: np.ndarray) -> None:
    atomic_write_bytes(path, np.ascontiguousarray(points, dtype="<f4").tobytes())


def write_uint16_png(path: Path, img: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(img.astype(np.uint16))):
            raise OSError(f"could not write {path}")
