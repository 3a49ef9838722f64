"""KITTI raw (synced + rectified) drive -> Drive.

<day>/calib_cam_to_cam.txt, calib_velo_to_cam.txt, calib_imu_to_velo.txt
<day>/<day>_drive_XXXX_sync/
    image_0X/data/*.png [+ timestamps.txt]    velodyne_points/data/*.bin [+ timestamps.txt]
    oxts/data/*.txt + oxts/timestamps.txt     tracklet_labels.xml
    sky_mask_0X/data, dynamic_mask_0X/data    gt/ (synthetic drives)
Poses: an explicit `poses=` file, else oxts/, else a poses*.txt (KITTI format) in the drive folder.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import invert_T
from gsmap.kitti.calib import camera_index, read_raw_calib
from gsmap.kitti.drive import Drive, Instance
from gsmap.kitti.frames import (build_frames, check_image_sizes, check_scan_sizes, match_files, numbered_files,
                                select)
from gsmap.kitti.oxts import oxts_to_T_world_imu, read_oxts_record, read_timestamps
from gsmap.kitti.poses import read_trajectory
from gsmap.kitti.tracklets import read_tracklets

log = logging.getLogger(__name__)


def find_pose_file(drive_dir: Path) -> Path | None:
    """A trajectory shipped inside the drive folder (poses.txt first, then poses_*.txt by name)."""
    cands = sorted(p for p in drive_dir.glob("poses*.txt") if p.is_file())
    cands.sort(key=lambda p: (p.name != "poses.txt", p.name))
    return cands[0] if cands else None


def external_poses(path: Path, fmt: str, n: int, T_cam_rect0: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """T_x_cam [n,4,4] of camera x from a trajectory of rectified camera 0, and its timestamps (TUM)."""
    traj = read_trajectory(path, fmt)
    if len(traj.T_world_cam) != n:
        raise InputError(f"pose count differs from the frame count: {len(traj.T_world_cam)} poses, {n} frames",
                         path)
    return traj.T_world_cam @ invert_T(T_cam_rect0)[None], traj.timestamps


def _timestamps(cands: list[Path], n: int, fallback: np.ndarray | None) -> np.ndarray:
    for p in cands:
        if p.is_file():
            t = read_timestamps(p)
            if len(t) != n:
                raise InputError(f"timestamp count differs from the frame count: {len(t)} timestamps, "
                                 f"{n} frames", p)
            return t
    return fallback if fallback is not None else 0.1 * np.arange(n)


def read_raw(drive_dir: str | Path, *, poses: Path | None = None, poses_format: str = "auto",
             camera: str = "image_02", frames: slice | None = None) -> Drive:
    drive_dir = Path(drive_dir)
    cam = camera_index(camera)
    cam_name = f"image_0{cam}"
    image_dir = drive_dir / cam_name / "data"
    images = numbered_files(image_dir, "png", "images")
    n = len(images)
    width, height = check_image_sizes(images)
    calib = read_raw_calib(drive_dir.parent, cam)
    keep = select(n, frames, drive_dir)

    # poses
    oxts_dir = drive_dir / "oxts"
    oxts = None
    if oxts_dir.is_dir():
        oxts_files = match_files(images, numbered_files(oxts_dir / "data", "txt", "OXTS"), oxts_dir / "data",
                                 "OXTS")
        oxts = np.stack([read_oxts_record(p) for p in oxts_files])
    ext_t = None
    if poses is None and oxts is None:
        poses = find_pose_file(drive_dir)
        if poses is None:
            raise InputError("no poses: the drive has no oxts/ folder and no poses*.txt", drive_dir,
                             "pass an external trajectory with --poses")
        log.info("no oxts/: using poses from %s", poses)
    if poses is not None:
        T_x_cam, ext_t = external_poses(Path(poses), poses_format, n, calib.T_cam_rect0)
        pose_source = str(poses)
    else:
        if calib.T_velo_imu is None:
            raise InputError("calibration file not found (needed to use oxts)",
                             drive_dir.parent / "calib_imu_to_velo.txt")
        # Mercator scale from the drive's frame 0 (as the devkit): a slice keeps the full drive's relative poses
        T_m_imu = oxts_to_T_world_imu(oxts[keep], lat0=float(oxts[0, 0]), path=oxts_dir)
        T_imu_cam = invert_T(calib.T_cam_velo @ calib.T_velo_imu)
        T_x_cam = np.tile(np.eye(4), (n, 1, 1))
        T_x_cam[keep] = T_m_imu @ T_imu_cam[None]
        pose_source = "oxts"
    gnss = tuple(float(v) for v in oxts[keep[0], :3]) if oxts is not None else None

    # lidar
    lidar_paths = None
    velo_dir = drive_dir / "velodyne_points" / "data"
    if velo_dir.is_dir():
        lidar_paths = match_files(images, numbered_files(velo_dir, "bin", "Velodyne scan"), velo_dir, "scan")
        check_scan_sizes([lidar_paths[i] for i in keep])

    t = _timestamps([drive_dir / cam_name / "timestamps.txt", oxts_dir / "timestamps.txt",
                     drive_dir / "velodyne_points" / "timestamps.txt"], n, ext_t)
    out_frames = build_frames(images, image_dir, T_x_cam, t, lidar_paths, calib.T_cam_velo, keep, drive_dir)

    instances: list[Instance] = []
    xml = drive_dir / "tracklet_labels.xml"
    if xml.is_file():
        instances = tracklet_instances(read_tracklets(xml), images, keep, out_frames, calib.T_cam_velo)
    gt = drive_dir / "gt"
    return Drive(root=drive_dir, layout="raw", K=calib.K, width=width, height=height, frames=out_frames,
                 instances=instances, gnss_origin=gnss, gt_dir=gt if gt.is_dir() else None, camera=cam_name,
                 pose_source=pose_source, T_cam_lidar=calib.T_cam_velo if lidar_paths else None)


def tracklet_instances(tracklets, images, keep, frames, T_cam_velo: np.ndarray) -> list[Instance]:
    """Box centre poses in the world of the selected frames; tracklets outside them are dropped."""
    index_of = {images[i].number: k for k, i in enumerate(keep)}
    out = []
    for tid, tr in enumerate(tracklets):
        T_velo_obj = tr.T_velo_obj()
        poses = {}
        for j in range(len(T_velo_obj)):
            k = index_of.get(tr.first_frame + j)
            if k is not None:
                poses[k] = frames[k].T_world_cam @ T_cam_velo @ T_velo_obj[j]
        if poses:
            out.append(Instance(id=tid, label=tr.object_type, size=tr.size_lwh, T_world_obj=poses))
    return out
