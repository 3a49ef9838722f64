"""Preview images: render beside the photo, and colourised depth."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from gsmap.io.images import write_rgb


def colourise_depth(depth: np.ndarray, alpha: np.ndarray | None = None, near: float | None = None,
                    far: float | None = None) -> np.ndarray:
    """depth [H,W] metres -> RGB uint8 [H,W,3] (turbo on inverse depth; black where empty)."""
    d = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(d) & (d > 0)
    if alpha is not None:
        valid &= np.asarray(alpha) > 0.05
    if not valid.any():
        return np.zeros(d.shape + (3,), np.uint8)
    inv = np.zeros_like(d)
    inv[valid] = 1.0 / d[valid]
    lo = 1.0 / far if far else np.percentile(inv[valid], 2)
    hi = 1.0 / near if near else np.percentile(inv[valid], 98)
    x = np.clip((inv - lo) / max(hi - lo, 1e-9), 0, 1)
    img = cv2.applyColorMap((x * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[:, :, ::-1].copy()
    img[~valid] = 0
    return img


@torch.no_grad()
def write_previews(graph, frames: dict, ids: list[int], out_dir: Path, *, backend: str = "cpu") -> list[Path]:
    out_dir = Path(out_dir)
    paths = []
    for fi in ids:
        fd = frames[fi]
        L = fd.levels[1]
        r = graph.render(fd.T_world_cam, L.K, L.width, L.height, t=float(fi), backend=backend)
        side = np.concatenate([L.rgb.numpy(), r.rgb.clamp(0, 1).numpy()], axis=1)
        paths.append(write_rgb(out_dir / f"{fi:010d}.png", side))
        paths.append(write_rgb(out_dir / f"{fi:010d}_depth.png", colourise_depth(r.depth.numpy(), r.alpha.numpy())))
    return paths
