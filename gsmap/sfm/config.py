"""Configuration of `gsmap triangulate`, with named presets."""
from __future__ import annotations

from dataclasses import dataclass

from gsmap.config import Config


@dataclass(frozen=True)
class TriangulateConfig(Config):
    features: str = "sift+nn"          # pipeline from gsmap.features (extractor+matcher)
    max_keypoints: int = 4096
    step: int = 1                      # use every step-th frame of the drive as a mapping frame
    # pairs from pose proximity
    max_pair_dist: float = 12.0        # camera centres at most this far apart (m) ...
    max_pair_angle: float = 30.0       # ... and optical axes at most this angle apart (deg)
    min_pair_dist: float = 0.05        # closer pairs see (almost) no parallax: skipped
    pairs_per_image: int = 8           # nearest partners kept per image
    # matching
    epipolar_px: float = 3.0           # Sampson distance to the epipolar line of the known poses
    use_masks: bool = True             # drop keypoints on the drive's sky / dynamic masks
    # triangulation + filtering
    max_reproj_px: float = 2.0         # every kept observation reprojects within this
    min_tri_angle_deg: float = 1.5     # largest angle between a point's viewing rays (COLMAP's default)
    min_depth_m: float = 0.5           # in front of every observing camera by at least this
    max_depth_m: float = 300.0         # beyond this the geometry is noise at KITTI baselines
    max_rel_std: float = 0.25          # position 1-sigma (1 px noise) over distance to the nearest camera
    min_track_length: int = 2
    refine_iters: int = 5              # Gauss-Newton steps on each point's reprojection error
    binary: bool = True                # COLMAP binary model (False: text)
    weights: str | None = None         # third-party weights folder (superpoint+superglue)


PRESETS: dict[str, TriangulateConfig] = {
    "default": TriangulateConfig(),
    "fast": TriangulateConfig(max_keypoints=2048, pairs_per_image=4),
    "dense": TriangulateConfig(max_keypoints=8192, pairs_per_image=12, max_pair_dist=20.0),
}
