"""Training data prepared once: per frame and per resolution level the image,
sky/dynamic masks, LiDAR depth map (scan projected with a z-buffer), scaled K."""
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


def prepare_frames(drive: Drive, frame_ids: list[int], scale: float, downscales: list[int],
                   with_gt: bool = False) -> dict[int, FrameData]:
    """Load and resize everything once (images, masks, LiDAR depth, GT depth)."""
    from gsmap.progress import bar

    out: dict[int, FrameData] = {}
    for fi in bar(frame_ids, desc="loading frames"):
        f = drive.frames[fi]
        img = drive.load_image(f)
        if img.shape[0] != drive.height or img.shape[1] != drive.width:
            raise InputError(f"image is {img.shape[1]}x{img.shape[0]}, the drive's camera is {drive.width}x{drive.height}",
                             f.image_path)
        sky = read_mask(f.sky_mask_path) if f.sky_mask_path is not None and f.sky_mask_path.is_file() else None
        dyn = read_mask(f.dynamic_mask_path) if f.dynamic_mask_path is not None and f.dynamic_mask_path.is_file() else None
        pts = None
        if f.lidar_path is not None and f.T_world_lidar is not None:
            p = drive.load_lidar(f)[:, :3].astype(np.float64)
            pts = p @ f.T_world_lidar[:3, :3].T + f.T_world_lidar[:3, 3]
        Tcw = invert_T(f.T_world_cam)
        fd = FrameData(fi, np.asarray(f.T_world_cam, dtype=np.float64))
        for d in downscales:
            s = scale / d
            W, H = max(1, int(round(drive.width * s))), max(1, int(round(drive.height * s)))
            K = scale_K(drive.K, W / drive.width)
            rgb = _resize(img, W, H)
            fd.levels[d] = LevelData(
                torch.as_tensor(K, dtype=torch.float32), W, H, torch.from_numpy(np.ascontiguousarray(rgb)).float(),
                torch.from_numpy(lidar_depth_map(pts, K, Tcw, W, H)) if pts is not None else None,
                torch.from_numpy(_resize(sky.astype(np.uint8), W, H, True) > 0) if sky is not None else None,
                torch.from_numpy(_resize(dyn.astype(np.uint8), W, H, True) > 0) if dyn is not None else None,
            )
        if with_gt and drive.gt_dir is not None:
            p = drive.gt_dir / "depth" / f"{f.name}.exr"
            if p.is_file():
                from gsmap.io.exr import read_depth_exr

                g = read_depth_exr(p)
                L = fd.levels[1]
                fd.gt_depth = torch.from_numpy(_resize(g, L.width, L.height, True).astype(np.float32))
        out[fi] = fd
    return out
