"""KITTI readers (raw, tracking, odometry) producing one `Drive`."""
from gsmap.kitti.drive import Drive, Frame, Instance, read_velodyne_bin

__all__ = ["Drive", "Frame", "Instance", "read_velodyne_bin"]
