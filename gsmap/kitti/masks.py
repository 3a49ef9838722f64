"""Dynamic masks from tracklets: each box's 8 corners, clipped at the near plane,
projected, filled as a convex hull, dilated -> dynamic_mask_0X/data/<frame>.png."""
from __future__ import annotations

import itertools
from pathlib import Path

import cv2
import numpy as np

from gsmap.geometry import invert_T
from gsmap.io.images import write_mask
from gsmap.kitti.drive import Drive, Frame
from gsmap.kitti.frames import mask_dir

NEAR = 0.05  # metres: the clipping plane in front of the camera
# the 12 edges of a box whose corners are indexed by bits (x, y, z)
_EDGES = [(a, b) for a, b in itertools.combinations(range(8), 2) if bin(a ^ b).count("1") == 1]


def box_corners(size_lwh: tuple[float, float, float]) -> np.ndarray:
    """[8,3] corners in the box frame (x along l, y along w, z along h), index bits = (x, y, z) signs."""
    l, w, h = size_lwh
    return np.array([[(l if i & 4 else -l) / 2, (w if i & 2 else -w) / 2, (h if i & 1 else -h) / 2]
                     for i in range(8)])


def clip_box_near(corners_cam: np.ndarray, near: float = NEAR) -> np.ndarray:
    """[8,3] box corners in the camera -> [M,3] vertices of the box clipped to z >= near
    (corners in front plus where the 12 edges cross the near plane). M = 0 if all behind."""
    z = corners_cam[:, 2]
    pts = [corners_cam[z >= near]]
    for a, b in _EDGES:
        if (z[a] >= near) != (z[b] >= near):
            s = (near - z[a]) / (z[b] - z[a])
            pts.append((corners_cam[a] + s * (corners_cam[b] - corners_cam[a]))[None])
    return np.concatenate(pts, axis=0)


def _clip_polygon(poly: np.ndarray, xmin: float, ymin: float, xmax: float, ymax: float) -> np.ndarray:
    """Sutherland-Hodgman against an axis-aligned rectangle; poly [P,2] convex, in order."""
    for axis, bound, keep_ge in ((0, xmin, True), (0, xmax, False), (1, ymin, True), (1, ymax, False)):
        if len(poly) == 0:
            break
        out = []
        for i in range(len(poly)):
            p, q = poly[i], poly[(i + 1) % len(poly)]
            pin = p[axis] >= bound if keep_ge else p[axis] <= bound
            qin = q[axis] >= bound if keep_ge else q[axis] <= bound
            if pin:
                out.append(p)
            if pin != qin:
                s = (bound - p[axis]) / (q[axis] - p[axis])
                out.append(p + s * (q - p))
        poly = np.array(out).reshape(-1, 2)
    return poly


def box_mask(K: np.ndarray, T_cam_obj: np.ndarray, size_lwh: tuple[float, float, float], width: int,
             height: int) -> np.ndarray:
    """bool [H,W]: pixels (centres at integers) inside the projection of the box."""
    mask = np.zeros((height, width), np.uint8)
    c = box_corners(size_lwh) @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    v = clip_box_near(c)
    if len(v) < 3:
        return mask.astype(bool)
    uv = (v @ K.T)
    uv = uv[:, :2] / uv[:, 2:3]
    hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    # clip in floating point before rasterizing: near-plane points can project far outside
    poly = _clip_polygon(hull, -1.0, -1.0, width, height)
    if len(poly) >= 3:
        shift = 4
        pts = np.round(poly * (1 << shift)).astype(np.int32)
        cv2.fillConvexPoly(mask, pts, 1, lineType=cv2.LINE_8, shift=shift)
    return mask.astype(bool)


def dynamic_mask(drive: Drive, frame: Frame, dilate_px: int = 4) -> np.ndarray:
    """bool [H,W]: union of the frame's projected tracklet boxes, dilated by `dilate_px`."""
    T_cam_world = invert_T(frame.T_world_cam)
    m = np.zeros((drive.height, drive.width), bool)
    for inst in drive.instances:
        T = inst.T_world_obj.get(frame.index)
        if T is not None:
            m |= box_mask(drive.K, T_cam_world @ T, inst.size, drive.width, drive.height)
    if dilate_px > 0 and m.any():
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate_px + 1, 2 * dilate_px + 1))
        m = cv2.dilate(m.astype(np.uint8), k) > 0
    return m


def dynamic_mask_path(frame: Frame) -> Path:
    return mask_dir(frame.image_path.parent, "dynamic") / f"{frame.name}.png"


def write_dynamic_masks(drive: Drive, *, dilate_px: int = 4) -> list[Path]:
    """Write one uint8 PNG (255 = dynamic) per frame, atomically, next to the images:
    image_0X/data -> dynamic_mask_0X/data/<frame>.png. Frames without boxes get an empty mask.
    Returns the paths in frame order; re-read the drive to see them on its frames."""
    from gsmap.progress import bar

    out = []
    for f in bar(drive.frames, desc="dynamic masks"):
        p = dynamic_mask_path(f)
        write_mask(p, dynamic_mask(drive, f, dilate_px))
        out.append(p)
    return out
