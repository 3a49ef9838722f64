"""Configuration of `bake-anchors`, with named presets."""
from __future__ import annotations

from dataclasses import dataclass

from gsmap.config import Config


@dataclass(frozen=True)
class AnchorConfig(Config):
    # selection (gsmap.anchors.selection). Defaults measured with
    # bench/anchors_selection_study.py on the town query set (queries up to +-1.5 m
    # and +-10 deg off the path): 4 m with lanes at +-1.5 m gave top-1 100% and
    # top-5 95% with 3 anchors per keyframe; adding +-10 deg yaw variants tripled
    # the library and lowered top-5 to 60% (VLAD barely tells the yaw variants of
    # one position apart, so they crowd the top-5), PCA-whitening lowered both.
    spacing: float = 4.0                        # metres of path between keyframes
    max_yaw: float = 15.0                       # degrees of heading change that force a keyframe
    lateral: tuple[float, ...] = (-1.5, 0.0, 1.5)  # metres along the camera x axis
    yaw: tuple[float, ...] = (0.0,)                 # degrees about the camera's vertical axis
    # rendering
    with_dynamic: bool = False                  # also render dynamic nodes at the source frame's time
    alpha_threshold: float = 0.5                # depth is +inf where accumulated opacity is below this
    backend: str = "auto"                       # renderer backend: auto (cuda if present, else cpu), cpu, cuda
    # features: pipelines of gsmap.features; the extractor part names the file
    features: tuple[str, ...] = ("sift+nn", "xfeat+lighterglue")   # XFeat: locate's "auto" fallback
    max_keypoints: int = 4096
    # global descriptor
    descriptor: str = "vlad"                    # vlad (over the first pipeline's local features)
    vlad_k: int = 64                            # codebook size
    pca_dim: int = 0                            # PCA-whitening to this many dims (0 = off)
    index: str = "auto"                         # faiss index: auto (flat up to 10k anchors, else ivf), flat, ivf, hnsw
    overwrite: bool = False                     # re-bake what exists


PRESETS: dict[str, AnchorConfig] = {
    "default": AnchorConfig(),
    # no viewpoint augmentation: one anchor per keyframe (smallest library)
    "sparse": AnchorConfig(lateral=(0.0,), yaw=(0.0,)),
    # the full viewpoint grid, twice as dense along the path
    "dense": AnchorConfig(spacing=2.0, max_yaw=10.0, yaw=(-10.0, 0.0, 10.0)),
}
