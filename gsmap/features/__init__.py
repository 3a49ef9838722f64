"""Local features and matchers behind one registry (design §2, issue 6).

    from gsmap.features import get_pipeline
    extractor, matcher = get_pipeline("sift+nn")

Pipelines: aliked+lightglue, disk+lightglue, xfeat+lighterglue, xfeat+mnn,
sift+nn, orb+bf, superpoint+superglue (weights from --weights DIR).
Keypoints everywhere: pixel (u, v), centres at integer coordinates.
"""
from gsmap.features.base import Extractor, Features, Matcher, Matches
from gsmap.features.h5 import list_features_h5, load_features_h5, save_features_h5
from gsmap.features.registry import ALIASES, DEFAULT_PIPELINE, available_pipelines, get_pipeline, resolve_name

__all__ = [
    "Features", "Matches", "Extractor", "Matcher", "get_pipeline", "available_pipelines", "resolve_name",
    "DEFAULT_PIPELINE", "ALIASES", "save_features_h5", "load_features_h5", "list_features_h5",
]
