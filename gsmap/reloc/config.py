"""Configuration of `locate` / `eval`, with named presets."""
from __future__ import annotations

from dataclasses import dataclass

from gsmap.config import Config


@dataclass(frozen=True)
class LocateConfig(Config):
    features: str = "sift+nn"          # pipeline from gsmap.features (extractor+matcher)
    # Pipelines tried in turn when `features` fails (comma-separated; each needs its anchor
    # features baked). "auto": xfeat+lighterglue when the library has XFeat features, which
    # is what sparse-textured scenes need (the highway: SIFT finds ~100 keypoints per
    # image and fails every query, XFeat matches ~700); "" = none.
    fallback: str = "auto"
    max_keypoints: int = 4096
    topk: int = 5                      # retrieved anchors verified by matching + PnP
    rerank: bool = True                # VLAD shortlist re-ranked by geometric verification (gsmap.anchors.rerank)
    early_accept_inliers: int = 150    # stop verifying candidates once one has this many inliers
    max_iters: int = 10                # render-and-refine iterations (paper: at most 10)
    tol_cm: float = 1.0                # stop when the pose moves by at most this ...
    tol_deg: float = 0.05              # ... and this angle
    ransac_px: float = 3.0             # RANSAC reprojection threshold (pixels)
    lift_window_px: int = 3            # depth lookup window for 2D->3D lifting
    render_match_radius_px: float = 0.0  # > 0: render iterations after the first match by guided mutual NN within this radius
    render_match_min_sim: float = 0.8  # ... and at least this descriptor cosine similarity
    refine_search_px: int = 3          # render<->query matches re-measured by NCC within this radius (0 = off)
    refine_patch_px: int = 5           # NCC patch half size: (2 * 5 + 1)^2 pixels
    refine_min_ncc: float = 0.6        # matches whose NCC peak is lower are dropped
    refine_min_kept: float = 0.2       # fewer refined matches than this fraction: keep the unrefined ones
    min_inliers: int = 30              # fewer -> failed
    min_inlier_ratio: float = 0.15     # inliers / lifted matches below this -> failed
    min_spread: float = 0.08           # inlier bounding-box area / image area below this -> failed
    max_pos_std_m: float = 0.25        # 1-sigma position uncertainty above this -> failed
    max_jump_m: float = 0.05           # not converged and the last iteration moved more -> unstable -> failed
    render_scale: float = 1.0          # render-and-refine resolution relative to the query
    weights: str | None = None         # folder with third-party weights (superpoint+superglue)


PRESETS: dict[str, LocateConfig] = {
    "default": LocateConfig(),
    "fast": LocateConfig(topk=3, max_iters=4, max_keypoints=2048, tol_cm=2.0, render_scale=0.75),
    "accurate": LocateConfig(topk=8, max_iters=10, max_keypoints=8192, tol_cm=0.5, tol_deg=0.02,
                             ransac_px=2.0),
}
