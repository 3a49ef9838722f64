"""KITTI odometry sequence -> Drive.

<root>/sequences/<seq>/{image_0|image_1|image_2|image_3}/*.png, velodyne/*.bin (optional),
calib.txt (P0..P3, Tr), times.txt (optional; else 0.1 s steps); <root>/poses/<seq>.txt
(T_world_cam0 per line). Masks mirror the images: <seq>/sky_mask_2/, <seq>/dynamic_mask_2/.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from gsmap.errors import InputError
from gsmap.kitti.calib import camera_index, read_odometry_calib
from gsmap.kitti.drive import Drive
from gsmap.kitti.frames import build_frames, check_image_sizes, check_scan_sizes, match_files, numbered_files, select
from gsmap.kitti.oxts import read_timestamps
from gsmap.kitti.raw import external_poses

log = logging.getLogger(__name__)


def read_odometry(seq_dir: str | Path, *, poses: Path | None = None, poses_format: str = "auto",
                  camera: str = "image_02", frames: slice | None = None) -> Drive:
    """`camera` image_0X selects sequences/<seq>/image_X; the default image_02 falls back to the
    grayscale image_0 when a sequence has no colour images."""
    seq_dir = Path(seq_dir)
    seq = seq_dir.name
    cam = camera_index(camera)
    if camera == "image_02" and not (seq_dir / "image_2").is_dir() and (seq_dir / "image_0").is_dir():
        log.info("%s has no image_2: using the grayscale image_0", seq_dir)
        cam = 0
    image_dir = seq_dir / f"image_{cam}"
    images = numbered_files(image_dir, "png", "images")
    n = len(images)
    width, height = check_image_sizes(images)
    velo_dir = seq_dir / "velodyne"
    calib = read_odometry_calib(seq_dir / "calib.txt", cam, need_velo=velo_dir.is_dir())
    keep = select(n, frames, seq_dir)

    if poses is None:
        poses = seq_dir.parent.parent / "poses" / f"{seq}.txt"
        if not poses.is_file():
            raise InputError("no poses: ground-truth pose file not found", poses,
                             "pass an external trajectory with --poses")
        pose_source = "poses.txt"
    else:
        pose_source = str(poses)
    T_x_cam, ext_t = external_poses(Path(poses), poses_format, n, calib.T_cam_rect0)

    lidar_paths = None
    if velo_dir.is_dir():
        lidar_paths = match_files(images, numbered_files(velo_dir, "bin", "Velodyne scan"), velo_dir, "scan")
        check_scan_sizes([lidar_paths[i] for i in keep])

    times = seq_dir / "times.txt"
    if times.is_file():
        t = read_timestamps(times)
        if len(t) != n:
            raise InputError(f"timestamp count differs from the frame count: {len(t)} times, {n} images", times)
    else:
        t = ext_t if ext_t is not None else 0.1 * np.arange(n)
    out_frames = build_frames(images, image_dir, T_x_cam, t, lidar_paths, calib.T_cam_velo, keep, seq_dir)
    return Drive(root=seq_dir, layout="odometry", K=calib.K, width=width, height=height, frames=out_frames,
                 instances=[], gnss_origin=None, gt_dir=None, camera=f"image_{cam}", pose_source=pose_source,
                 sequence=seq, T_cam_lidar=calib.T_cam_velo if lidar_paths else None)
