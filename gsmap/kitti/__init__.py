"""KITTI readers (raw, tracking, odometry) producing one `Drive`."""
from gsmap.kitti.drive import Drive, Frame, Instance, read_velodyne_bin
from gsmap.kitti.read import detect_layout, read_drive

__all__ = ["Drive", "Frame", "Instance", "read_velodyne_bin", "read_drive", "detect_layout"]
