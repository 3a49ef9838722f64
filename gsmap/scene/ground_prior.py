"""A road-surface prior for drives without LiDAR.

Triangulated points are sparse (a 24-frame synthetic town gives ~1,600) and
almost absent on the low-texture road, so a LiDAR-free map fills the road with
whatever random points survive and renders it at the wrong depth (median
relative error ~550 % in the bottom third of the image, measured on the town
anchors). Driving cameras sit at a fixed height over a locally planar road:
per training camera we fit the plane under it to the triangulated points below
and in front of it (RANSAC in the camera frame, y down), fall back to the
drive's median plane where a camera has too few points, and seed points on that
plane in front of the camera; random fill points in the free space between the
camera and that road are not added. Training then refines them like any others.
"""
from __future__ import annotations

import logging

import numpy as np

from gsmap.kitti.drive import Drive

log = logging.getLogger("gsmap.scene")

# Where road points are looked for and seeded, in the camera frame (metres).
_SEARCH = {"x": 10.0, "y": (0.5, 3.5), "z": (2.0, 40.0)}
_SEED = {"x": 8.0, "z": (3.0, 40.0)}


def fit_ground_plane(pc: np.ndarray, rng: np.random.Generator, threshold: float = 0.08,
                     iters: int = 200, min_inliers: int = 10) -> np.ndarray | None:
    """RANSAC plane y = a x + b z + c through camera-frame points pc [N,3]
    (y down) -> (a, b, c), or None. Refit by least squares on the inliers."""
    if len(pc) < 3:
        return None
    A = np.c_[pc[:, 0], pc[:, 2], np.ones(len(pc))]
    best, best_n = None, 0
    for _ in range(iters):
        s = rng.choice(len(pc), 3, replace=False)
        try:
            coef = np.linalg.solve(A[s], pc[s, 1])
        except np.linalg.LinAlgError:
            continue
        n = int((np.abs(A @ coef - pc[:, 1]) < threshold).sum())
        if n > best_n:
            best, best_n = coef, n
    if best is None or best_n < min_inliers:
        return None
    inl = np.abs(A @ best - pc[:, 1]) < threshold
    return np.linalg.lstsq(A[inl], pc[inl, 1], rcond=None)[0]


def fit_camera_planes(drive: Drive, frame_ids: list[int], xyz: np.ndarray, seed: int = 0) -> dict[int, np.ndarray]:
    """Road plane (a, b, c) of y = a x + b z + c in each training camera's frame, fitted
    to the points xyz [N,3] below and in front of it; cameras with too few points get
    the median plane. Empty when no camera has one."""
    rng = np.random.default_rng(seed + 7)
    planes: dict[int, np.ndarray] = {}
    for i in frame_ids:
        T_cw = np.linalg.inv(drive.frames[i].T_world_cam)
        pc = xyz @ T_cw[:3, :3].T + T_cw[:3, 3]
        sel = ((np.abs(pc[:, 0]) < _SEARCH["x"]) & (pc[:, 1] > _SEARCH["y"][0]) & (pc[:, 1] < _SEARCH["y"][1])
               & (pc[:, 2] > _SEARCH["z"][0]) & (pc[:, 2] < _SEARCH["z"][1]))
        plane = fit_ground_plane(pc[sel], rng)
        if plane is not None:
            planes[i] = plane
    if not planes:
        log.warning("no road plane found under any training camera: no ground prior")
        return {}
    fallback = np.median(np.array(list(planes.values())), axis=0)
    log.info("ground prior: road plane fitted under %d of %d cameras (median camera height %.2f m)",
             len(planes), len(frame_ids), float(fallback[2]))
    return {i: planes.get(i, fallback) for i in frame_ids}


def ground_prior_points(drive: Drive, planes: dict[int, np.ndarray], n_points: int, seed: int = 0) -> np.ndarray:
    """About n_points world points [M,3] on the road planes in front of their cameras."""
    if not planes:
        return np.zeros((0, 3))
    rng = np.random.default_rng(seed + 8)
    per_cam = max(1, n_points // len(planes))
    out = []
    for i, (a, b, c) in planes.items():
        x = rng.uniform(-_SEED["x"], _SEED["x"], per_cam)
        # Denser near the camera, where a metre covers more pixels.
        z = _SEED["z"][0] + (_SEED["z"][1] - _SEED["z"][0]) * rng.uniform(0, 1, per_cam) ** 2
        pc = np.c_[x, a * x + b * z + c, z]
        T_wc = drive.frames[i].T_world_cam
        out.append(pc @ T_wc[:3, :3].T + T_wc[:3, 3])
    return np.concatenate(out)


def over_the_road(drive: Drive, planes: dict[int, np.ndarray], xyz: np.ndarray, margin: float = 0.15) -> np.ndarray:
    """[N] bool: points in the free space between the camera's level and the road in
    front of their nearest camera (where random fill points only make floaters: without
    LiDAR nothing pushes them out of the view of the road)."""
    if not planes or not len(xyz):
        return np.zeros(len(xyz), bool)
    from scipy.spatial import cKDTree

    ids = list(planes)
    centres = np.array([drive.frames[i].T_world_cam[:3, 3] for i in ids])
    _, nearest = cKDTree(centres).query(xyz, k=1)
    out = np.zeros(len(xyz), bool)
    for k, i in enumerate(ids):
        sel = np.nonzero(nearest == k)[0]
        if not len(sel):
            continue
        T_cw = np.linalg.inv(drive.frames[i].T_world_cam)
        pc = xyz[sel] @ T_cw[:3, :3].T + T_cw[:3, 3]
        a, b, c = planes[i]
        road_y = a * pc[:, 0] + b * pc[:, 2] + c
        out[sel] = ((pc[:, 1] > 0.3) & (pc[:, 1] < road_y - margin) & (pc[:, 2] > 0)
                    & (pc[:, 2] < _SEED["z"][1]) & (np.abs(pc[:, 0]) < _SEED["x"]))
    return out
