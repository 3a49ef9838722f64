"""KITTI readers (raw, tracking, odometry) producing one `Drive`.

    from gsmap.kitti import read_drive
    drive = read_drive(path, poses=None, poses_format="auto", camera="image_02", frames=None, seq=None)

Layouts (detected from `path`, see `gsmap.kitti.read`):
- raw: `<day>/<day>_drive_XXXX_sync/` (or the day folder with one drive); calib in the day folder;
  poses from `poses=`, else `oxts/`, else a `poses*.txt` (KITTI format) in the drive folder.
- tracking: `<root>/image_02/<seq>` or `<root>` + `seq`; oxts/<seq>.txt, calib/<seq>.txt, label_02/<seq>.txt.
- odometry: `<root>/sequences/<seq>` (poses at `<root>/poses/<seq>.txt`) or `<root>` + `seq`.

Conventions fixed here:
- World = the camera of the first kept frame (camera 2 by default); T_world_cam is camera-to-world.
- P_rect_0x = K [I | t], t = K^-1 P[:,3] (exact, not only KITTI's t_x); calib rotations are projected
  onto SO(3) (KITTI prints 7 digits).
- OXTS -> Mercator with the scale cos(lat) of the drive's frame 0 (devkit convertOxtsToPose).
- External trajectories (KITTI 12 numbers or TUM t tx ty tz qx qy qz qw) give rectified camera 0,
  one pose per image frame of the whole drive (before `frames=`).
- Boxes (tracklet XML, label_02) become `Instance.T_world_obj` at the box centre, box frame x forward
  (l), y left (w), z up (h); label_02 boxes carry only the heading ry.
- Masks mirror the image folder: image_02/data -> sky_mask_02/data, dynamic_mask_02/data (raw);
  image_02/<seq> -> dynamic_mask_02/<seq> (tracking); image_2 -> dynamic_mask_2 (odometry).
- Timestamps: image_0X/timestamps.txt, else oxts/, else velodyne_points/ (raw); times.txt (odometry);
  TUM stamps; else 0.1 s steps; always seconds since the first kept frame.
- Every malformed input raises `InputError` (one line: file and problem).
"""
from gsmap.kitti.drive import Drive, Frame, Instance, read_velodyne_bin
from gsmap.kitti.read import detect_layout, read_drive

__all__ = ["Drive", "Frame", "Instance", "read_velodyne_bin", "read_drive", "detect_layout"]
