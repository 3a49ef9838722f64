"""Image pairs from pose proximity, and hloc's pairs file ("name0 name1" a line)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gsmap.errors import InputError
from gsmap.io.atomic import atomic_write_text


def pairs_from_poses(T_world_cam: np.ndarray, *, max_dist: float, max_angle_deg: float,
                     min_dist: float = 0.0, per_image: int = 8) -> list[tuple[int, int]]:
    """Pairs (i, j), i < j, of cameras [F,4,4] whose centres are within [min_dist, max_dist]
    metres and whose optical axes differ by at most max_angle_deg; each image keeps its
    `per_image` nearest partners (a pair survives if either side keeps it)."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    C = T[:, :3, 3]
    z = T[:, :3, 2]
    d = np.linalg.norm(C[:, None] - C[None], axis=2)
    cos = np.clip(z @ z.T, -1.0, 1.0)
    ok = (d <= max_dist) & (d >= min_dist) & (cos >= np.cos(np.radians(max_angle_deg)))
    np.fill_diagonal(ok, False)
    keep: set[tuple[int, int]] = set()
    for i in range(len(T)):
        cand = np.flatnonzero(ok[i])
        cand = cand[np.argsort(d[i, cand], kind="stable")][:per_image]
        keep.update((min(i, int(j)), max(i, int(j))) for j in cand)
    return sorted(keep)


def write_pairs(path: str | Path, names: list[str], pairs: list[tuple[int, int]]) -> Path:
    return atomic_write_text(path, "".join(f"{names[i]} {names[j]}\n" for i, j in pairs))


def read_pairs(path: str | Path) -> list[tuple[str, str]]:
    path = Path(path)
    if not path.is_file():
        raise InputError("pairs file not found", path)
    out = []
    for k, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 2:
            raise InputError(f"line {k}: expected two image names, got {len(parts)} fields", path)
        out.append((parts[0], parts[1]))
    return out
