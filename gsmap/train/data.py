"""Training data of one frame: per resolution level the image, sky/dynamic masks,
LiDAR depth map (scan projected with a z-buffer), scaled K. The build reads
frames through gsmap.train.frame_store (decoded on demand, a bounded number kept)."""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
import torch

from gsmap.errors import InputError
from gsmap.geometry import invert_T
from gsmap.io.images import read_mask
from gsmap.kitti.drive import Drive

log = logging.getLogger("gsmap.train")


def parse_frames(spec: str | None, n: int) -> range:
    """'A:B' (B exclusive, either may be empty) -> range over drive frames."""
    if spec is None or spec == "":
        return range(n)
    try:
        a, b = (spec.split(":") + [""])[:2] if ":" in spec else (spec, "")
        a_i = int(a) if a else 0
        b_i = int(b) if b else n
    except ValueError:
        raise InputError(f"--frames must look like A:B, got '{spec}'") from None
    if a_i < 0 or b_i > n or a_i >= b_i:
        raise InputError(f"--frames {spec} is outside the drive's {n} frames")
    return range(a_i, b_i)


def split_frames(drive: Drive, frames: str | None, stride: int, holdout: int) -> tuple[list[int], list[int]]:
    """(training frame indices, held-out frame indices). Held out: every `holdout`-th
    selected frame, offset by holdout//2 so they sit between training frames."""
    if stride < 1:
        raise InputError("--stride must be >= 1")
    sel = list(parse_frames(frames, len(drive.frames)))[::stride]
    if holdout and holdout > 1 and len(sel) >= holdout:
        held = [f for k, f in enumerate(sel) if k % holdout == holdout // 2]
    else:
        held = []
    train = [f for f in sel if f not in set(held)]
    if len(train) < 2:
        raise InputError(f"only {len(train)} training frames selected", drive.root, "widen --frames or lower --stride")
    return train, held


def scale_K(K: np.ndarray, s: float) -> np.ndarray:
    """Intrinsics for an image resized by s (pixel centres at integers)."""
    from gsmap.geometry import scale_intrinsics

    return scale_intrinsics(K, s, s)


def lidar_depth_map(points_world: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray, W: int, H: int) -> np.ndarray:
    """[H,W] float32 z-depth of the nearest LiDAR return per pixel, 0 where none."""
    pc = points_world @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = pc[:, 2]
    ok = z > 0.5
    pc, z = pc[ok], z[ok]
    u = np.round(K[0, 0] * pc[:, 0] / z + K[0, 2]).astype(np.int64)
    v = np.round(K[1, 1] * pc[:, 1] / z + K[1, 2]).astype(np.int64)
    ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    buf = np.full(W * H, np.inf)
    np.minimum.at(buf, v[ok] * W + u[ok], z[ok])
    buf[~np.isfinite(buf)] = 0
    return buf.reshape(H, W).astype(np.float32)


@dataclass
class LevelData:
    K: torch.Tensor            # [3,3]
    width: int
    height: int
    rgb: torch.Tensor          # [H,W,3]
    lidar: torch.Tensor | None # [H,W] 0 = no return
    sky: torch.Tensor | None   # [H,W] bool
    dynamic: torch.Tensor | None
    depth_prior: torch.Tensor | None = None   # [H,W] 0 = none: depth of the prior points (no LiDAR)


@dataclass
class FrameData:
    index: int
    T_world_cam: np.ndarray
    levels: dict[int, LevelData] = field(default_factory=dict)   # downscale -> data
    gt_depth: torch.Tensor | None = None                        # [H,W] at level 1 (synthetic drives)


def _resize(a: np.ndarray, W: int, H: int, nearest: bool = False) -> np.ndarray:
    if a.shape[1] == W and a.shape[0] == H:
        return a
    return cv2.resize(a, (W, H), interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)


def level_size(drive: Drive, scale: float, downscale: int) -> tuple[int, int, np.ndarray]:
    """(W, H, K [3,3]) of a resolution level: the drive's camera at scale / downscale."""
    s = scale / downscale
    W, H = max(1, int(round(drive.width * s))), max(1, int(round(drive.height * s)))
    return W, H, scale_K(drive.K, W / drive.width)


def level_rgb(img: np.ndarray, W: int, H: int) -> np.ndarray:
    """[H,W,3] float32 C-contiguous: the decoded image at a level's size."""
    return np.ascontiguousarray(_resize(img, W, H), dtype=np.float32)


def level_mask(mask: np.ndarray, W: int, H: int) -> np.ndarray:
    """[H,W] bool: a mask at a level's size (nearest, so it stays a mask)."""
    return _resize(mask.astype(np.uint8), W, H, True) > 0


def optional_mask(path) -> np.ndarray | None:
    return read_mask(path) if path is not None and path.is_file() else None


def check_image_size(drive: Drive, fi: int, size: tuple[int, int]) -> None:
    """Refuse a frame whose (width, height) is not the drive camera's."""
    if size != (drive.width, drive.height):
        raise InputError(f"image is {size[0]}x{size[1]}, the drive's camera is {drive.width}x{drive.height}",
                         drive.frames[fi].image_path)


def check_image_sizes(drive: Drive, frame_ids: list[int]) -> None:
    """The size check of every frame from the image headers (nothing decoded), so a
    wrong frame stops the build before training, not when its turn comes."""
    from gsmap.io.images import image_size

    for fi in frame_ids:
        check_image_size(drive, fi, image_size(drive.frames[fi].image_path))


def load_image(drive: Drive, fi: int) -> np.ndarray:
    """[H,W,3] float32 full-resolution image of frame fi, size checked."""
    img = drive.load_image(drive.frames[fi])
    check_image_size(drive, fi, (img.shape[1], img.shape[0]))
    return img


def load_frame(drive: Drive, fi: int, scale: float, downscales: list[int], with_gt: bool = False,
               depth_points: np.ndarray | None = None) -> FrameData:
    """Frame fi decoded and resized for every level (image, masks, LiDAR depth, GT depth).
    depth_points [N,3] (world): for a frame without LiDAR, their z-buffered depth is the
    level's `depth_prior` (a LiDAR-free build's stand-in for the LiDAR term)."""
    f = drive.frames[fi]
    img = load_image(drive, fi)
    sky = optional_mask(f.sky_mask_path)
    dyn = optional_mask(f.dynamic_mask_path)
    pts = None
    if f.lidar_path is not None and f.T_world_lidar is not None:
        p = drive.load_lidar(f)[:, :3].astype(np.float64)
        pts = p @ f.T_world_lidar[:3, :3].T + f.T_world_lidar[:3, 3]
    Tcw = invert_T(f.T_world_cam)
    fd = FrameData(fi, np.asarray(f.T_world_cam, dtype=np.float64))
    for d in downscales:
        W, H, K = level_size(drive, scale, d)
        fd.levels[d] = LevelData(
            torch.as_tensor(K, dtype=torch.float32), W, H, torch.from_numpy(level_rgb(img, W, H)),
            torch.from_numpy(lidar_depth_map(pts, K, Tcw, W, H)) if pts is not None else None,
            torch.from_numpy(level_mask(sky, W, H)) if sky is not None else None,
            torch.from_numpy(level_mask(dyn, W, H)) if dyn is not None else None,
            torch.from_numpy(lidar_depth_map(depth_points, K, Tcw, W, H))
            if pts is None and depth_points is not None else None,
        )
    if with_gt and drive.gt_dir is not None:
        p = drive.gt_dir / "depth" / f"{f.name}.exr"
        if p.is_file():
            from gsmap.io.exr import read_depth_exr

            g = read_depth_exr(p)
            L = fd.levels[1]
            fd.gt_depth = torch.from_numpy(_resize(g, L.width, L.height, True).astype(np.float32))
    return fd
