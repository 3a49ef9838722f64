"""The `Drive`: what every reader (and `synth`) produces, and all later stages read.

Readers apply the KITTI calibration chain once; nothing else reads calib files.
World frame: metric, origin at the first frame's camera (camera 2 for raw and
tracking, camera 0/2 for odometry), so for KITTI the world's "up" is -y.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gsmap.errors import InputError


@dataclass(frozen=True)
class Frame:
    """One camera frame of a drive."""

    index: int                           # position in the drive (0..F-1)
    name: str                            # file stem, e.g. "0000000012"
    timestamp: float                     # seconds since the first frame
    image_path: Path
    T_world_cam: np.ndarray              # [4,4] camera-to-world
    lidar_path: Path | None = None
    T_world_lidar: np.ndarray | None = None   # [4,4]
    sky_mask_path: Path | None = None         # uint8 PNG, 255 = sky
    dynamic_mask_path: Path | None = None     # uint8 PNG, 255 = dynamic


@dataclass(frozen=True)
class Instance:
    """A tracked object. Object frame: origin at the box centre, x forward
    (length l), y left (width w), z up (height h)."""

    id: int
    label: str                           # KITTI class: Car, Van, Truck, Pedestrian, Cyclist, ...
    size: tuple[float, float, float]     # (l, w, h) metres
    T_world_obj: dict[int, np.ndarray]   # frame index -> [4,4] box centre pose

    @property
    def frames(self) -> list[int]:
        return sorted(self.T_world_obj)

    def path_length(self) -> float:
        c = np.array([self.T_world_obj[f][:3, 3] for f in self.frames])
        return float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) if len(c) > 1 else 0.0

    @property
    def is_vehicle(self) -> bool:
        return self.label in ("Car", "Van", "Truck", "Tram", "Bus")

    @property
    def is_person(self) -> bool:
        return self.label in ("Pedestrian", "Person_sitting", "Cyclist", "Person")


@dataclass(frozen=True)
class Drive:
    """A camera drive with poses, optional LiDAR, masks and tracklets."""

    root: Path
    layout: str                          # "raw" | "tracking" | "odometry"
    K: np.ndarray                        # [3,3] intrinsics of the camera (pixel centres at integers)
    width: int
    height: int
    frames: list[Frame]
    instances: list[Instance] = field(default_factory=list)
    gnss_origin: tuple[float, float, float] | None = None   # (lat, lon, alt) of the world origin
    gt_dir: Path | None = None           # synthetic drives: gt/ folder with depth etc.
    camera: str = "image_02"
    # additions (readers fill them; all optional):
    pose_source: str | None = None       # "oxts", "poses.txt" (odometry) or the external trajectory file
    sequence: str | None = None          # tracking / odometry sequence id
    T_cam_lidar: np.ndarray | None = None     # [4,4] Velodyne -> camera (same for every frame)

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def has_lidar(self) -> bool:
        return any(f.lidar_path is not None for f in self.frames)

    def load_lidar(self, frame: Frame | int) -> np.ndarray:
        """Velodyne scan of a frame: [M,4] float32 (x, y, z, reflectance) in the LiDAR frame."""
        f = self.frames[frame] if isinstance(frame, int) else frame
        if f.lidar_path is None:
            raise InputError("this frame has no LiDAR scan", self.root)
        return read_velodyne_bin(f.lidar_path)

    def load_image(self, frame: Frame | int) -> np.ndarray:
        """[H,W,3] float32 RGB in [0,1] (grayscale images are repeated to 3 channels)."""
        from gsmap.io.images import read_rgb
        f = self.frames[frame] if isinstance(frame, int) else frame
        return read_rgb(f.image_path)

    def camera_centres(self) -> np.ndarray:
        """[F,3] camera centres in world."""
        return np.array([f.T_world_cam[:3, 3] for f in self.frames])

    def path_length(self) -> float:
        c = self.camera_centres()
        return float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) if len(c) > 1 else 0.0

    def subset(self, indices: list[int]) -> "Drive":
        """A drive of some frames (indices into self.frames), instances kept by frame index."""
        from dataclasses import replace
        return replace(self, frames=[self.frames[i] for i in indices])


def read_velodyne_bin(path: Path) -> np.ndarray:
    """KITTI .bin: float32 x, y, z, reflectance. Refuses truncated or non-finite scans."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise InputError(f"cannot read LiDAR scan: {e.strerror}", path) from None
    if len(raw) % 16 != 0:
        raise InputError(
            f"truncated Velodyne scan: {len(raw)} bytes is not a multiple of 16 (4 float32 per point)",
            path, "re-extract the scan",
        )
    pts = np.frombuffer(raw, dtype=np.float32).reshape(-1, 4)
    if not np.all(np.isfinite(pts[:, :3])):
        raise InputError("non-finite coordinates in Velodyne scan", path)
    return pts
