"""The build's frames, decoded on demand with at most `capacity` kept (least
recently used dropped), so memory stays bounded however long the drive is.

- `frame_store`: frame index -> FrameData (every level, as gsmap.train.data loads it),
  read by the training loop, the evaluation and the previews.
- `level1_images` / `level1_skies`: frame index -> [H,W,3] float32 image /
  [H,W] bool sky mask at the training resolution, the `images` / `sky` the
  initialisation (gsmap.scene.build_graph.init_graph) colours points from; only
  the image (or mask) is decoded, not the LiDAR depth maps of a whole FrameData.

All of them are read-only Mappings whose keys are known without decoding
anything (`in`, `len` and iteration are free); a value is decoded on a miss.
"""
from __future__ import annotations

import numpy as np

from gsmap.kitti.drive import Drive
from gsmap.lru import LRUMapping
from gsmap.train.data import (FrameData, check_image_sizes, level_mask, level_rgb, level_size, load_frame, load_image,
                              optional_mask)


def frame_store(drive: Drive, frame_ids: list[int], scale: float, downscales: list[int], *, with_gt: bool = False,
                capacity: int = 96, depth_points: np.ndarray | None = None) -> LRUMapping[FrameData]:
    """frame index -> FrameData for `frame_ids`; every frame's image size is checked
    from its header first (InputError before anything is trained). depth_points: see
    gsmap.train.data.load_frame."""
    check_image_sizes(drive, frame_ids)
    return LRUMapping(frame_ids, lambda fi: load_frame(drive, fi, scale, downscales, with_gt, depth_points), capacity)


def level1_images(drive: Drive, frame_ids: list[int], scale: float, capacity: int) -> LRUMapping[np.ndarray]:
    """frame index -> [H,W,3] float32, equal to frame_store(...)[i].levels[1].rgb.numpy()."""
    W, H, _ = level_size(drive, scale, 1)
    return LRUMapping(frame_ids, lambda fi: level_rgb(load_image(drive, fi), W, H), capacity)


def level1_skies(drive: Drive, frame_ids: list[int], scale: float, capacity: int) -> LRUMapping[np.ndarray]:
    """frame index -> [H,W] bool for the frames that have a sky mask file (the
    frames whose levels[1].sky is not None), equal to that mask's numpy()."""
    W, H, _ = level_size(drive, scale, 1)
    with_mask = [fi for fi in frame_ids if _has_file(drive.frames[fi].sky_mask_path)]
    return LRUMapping(with_mask, lambda fi: level_mask(optional_mask(drive.frames[fi].sky_mask_path), W, H), capacity)


def _has_file(path) -> bool:
    return path is not None and path.is_file()
