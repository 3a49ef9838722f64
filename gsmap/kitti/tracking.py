"""KITTI tracking sequence -> Drive.

<root>/image_02/<seq>/*.png   velodyne/<seq>/*.bin (optional)   oxts/<seq>.txt (one line a frame)
<root>/calib/<seq>.txt        label_02/<seq>.txt (optional)
Masks mirror the images: <root>/sky_mask_02/<seq>/, <root>/dynamic_mask_02/<seq>/.
No timestamps in this layout: frames are 0.1 s apart (10 Hz).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import invert_T
from gsmap.kitti.calib import camera_index, read_tracking_calib
from gsmap.kitti.drive import Drive, Instance
from gsmap.kitti.frames import (build_frames, check_image_sizes, check_scan_sizes, match_files, numbered_files,
                                select)
from gsmap.kitti.labels import T_rect0_obj, read_label_02
from gsmap.kitti.oxts import oxts_to_T_world_imu, read_oxts_file
from gsmap.kitti.raw import external_poses


def read_tracking(root: str | Path, seq: str, *, poses: Path | None = None, poses_format: str = "auto",
                  camera: str = "image_02", frames: slice | None = None) -> Drive:
    root = Path(root)
    cam = camera_index(camera)
    cam_name = f"image_0{cam}"
    image_dir = root / cam_name / seq
    images = numbered_files(image_dir, "png", "images")
    n = len(images)
    width, height = check_image_sizes(images)
    oxts_path = root / "oxts" / f"{seq}.txt"
    calib = read_tracking_calib(root / "calib" / f"{seq}.txt", cam, need_imu=poses is None)
    keep = select(n, frames, root)

    oxts = None
    if oxts_path.is_file() or poses is None:
        oxts = read_oxts_file(oxts_path)
        if len(oxts) != n:
            raise InputError(f"OXTS line count differs from the frame count: {len(oxts)} lines, {n} images",
                             oxts_path)
    if poses is not None:
        T_x_cam, _ = external_poses(Path(poses), poses_format, n, calib.T_cam_rect0)
        pose_source = str(poses)
    else:
        T_x_cam = np.tile(np.eye(4), (n, 1, 1))
        T_imu_cam = invert_T(calib.T_cam_velo @ calib.T_velo_imu)
        T_x_cam[keep] = oxts_to_T_world_imu(oxts[keep], lat0=float(oxts[0, 0]), path=oxts_path) @ T_imu_cam[None]
        pose_source = "oxts"
    gnss = tuple(float(v) for v in oxts[keep[0], :3]) if oxts is not None else None

    lidar_paths = None
    velo_dir = root / "velodyne" / seq
    if velo_dir.is_dir():
        lidar_paths = match_files(images, numbered_files(velo_dir, "bin", "Velodyne scan"), velo_dir, "scan")
        check_scan_sizes([lidar_paths[i] for i in keep])

    out_frames = build_frames(images, image_dir, T_x_cam, 0.1 * np.arange(n), lidar_paths, calib.T_cam_velo,
                              keep, root)
    instances: list[Instance] = []
    label_path = root / "label_02" / f"{seq}.txt"
    if label_path.is_file():
        index_of = {images[i].number: k for k, i in enumerate(keep)}
        for tid, tr in sorted(read_label_02(label_path).items()):
            poses_obj = {}
            for fnum, box in zip(tr.frames, tr.boxes):
                k = index_of.get(fnum)
                if k is not None:
                    poses_obj[k] = out_frames[k].T_world_cam @ calib.T_cam_rect0 @ T_rect0_obj(*box)
            if poses_obj:
                hwl = np.median(np.array(tr.boxes)[:, :3], axis=0)
                instances.append(Instance(id=tid, label=tr.label, size=(float(hwl[2]), float(hwl[1]), float(hwl[0])),
                                          T_world_obj=poses_obj))
    return Drive(root=root, layout="tracking", K=calib.K, width=width, height=height, frames=out_frames,
                 instances=instances, gnss_origin=gnss, gt_dir=None, camera=cam_name, pose_source=pose_source,
                 sequence=seq, T_cam_lidar=calib.T_cam_velo if lidar_paths else None)
