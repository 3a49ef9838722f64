"""OpenEXR depth maps: float32 z-depth in metres, +inf where nothing was hit.

One channel named "Z" (the OpenEXR convention for depth), ZIP compression.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gsmap.errors import InputError
from gsmap.io.atomic import atomic_path


def write_depth_exr(path: str | Path, depth: np.ndarray) -> Path:
    """depth [H,W] float32 z-depth (inf = empty) -> EXR, atomically."""
    import OpenEXR

    d = np.ascontiguousarray(np.asarray(depth, dtype=np.float32))
    if d.ndim != 2:
        raise ValueError(f"depth must be [H,W], got {d.shape}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp:
        with OpenEXR.File(header, {"Z": d}) as f:
            f.write(str(tmp))
    return Path(path)


def read_depth_exr(path: str | Path) -> np.ndarray:
    """EXR with a Z (or single) channel -> float32 [H,W]."""
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise InputError("depth EXR not found", path)
    try:
        with OpenEXR.File(str(path)) as f:
            ch = f.channels()
            key = "Z" if "Z" in ch else (next(iter(ch)) if len(ch) == 1 else None)
            if key is None:
                raise InputError(f"EXR has no Z channel (channels: {', '.join(ch)})", path)
            arr = np.asarray(ch[key].pixels, dtype=np.float32)
    except InputError:
        raise
    except Exception as e:
        raise InputError(f"not a readable OpenEXR file ({e})", path) from None
    if arr.ndim != 2:
        raise InputError(f"depth EXR must have one channel, got shape {arr.shape}", path)
    return arr
