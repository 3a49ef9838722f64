"""A picture to check a drive by eye: LiDAR points projected into the camera
image, coloured by depth (near = red, far = blue)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from gsmap.geometry import invert_T
from gsmap.io.images import to_uint8, write_rgb


def lidar_overlay(drive_dir: str | Path, frame: int = 0, out_path: str | Path | None = None,
                  max_depth: float = 40.0, radius: int = 1) -> np.ndarray:
    """Project frame `frame`'s Velodyne scan into image_02 through the drive's
    calibration (as `gsmap.kitti.read_drive` applies it) and draw each point as
    a dot coloured by its depth. Returns the RGB uint8 picture [H,W,3]; writes
    it to `out_path` (PNG) when given."""
    from gsmap.kitti import read_drive

    drive = read_drive(drive_dir)
    f = drive.frames[frame]
    img = to_uint8(drive.load_image(f))
    pts = drive.load_lidar(f)[:, :3].astype(np.float64)
    T_cam_lidar = invert_T(f.T_world_cam) @ f.T_world_lidar
    p = pts @ T_cam_lidar[:3, :3].T + T_cam_lidar[:3, 3]
    p = p[p[:, 2] > 0.5]
    uv = p @ drive.K.T
    uv = uv[:, :2] / uv[:, 2:3]
    ok = (uv[:, 0] >= 0) & (uv[:, 0] <= drive.width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= drive.height - 1)
    uv, z = uv[ok], p[ok, 2]
    order = np.argsort(-z)   # far points first, near ones drawn on top
    t = np.clip(z[order] / max_depth, 0.0, 1.0)
    colours = cv2.applyColorMap((255 * (1.0 - t)).astype(np.uint8)[:, None], cv2.COLORMAP_JET)[:, 0, ::-1]
    out = img.copy()
    for (u, v), c in zip(np.round(uv[order]).astype(int), colours):
        cv2.circle(out, (int(u), int(v)), radius, tuple(int(x) for x in c), -1)
    if out_path is not None:
        write_rgb(out_path, out)
    return out
