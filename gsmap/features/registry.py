"""One registry of extractor + matcher pipelines, looked up by name.

    extractor, matcher = get_pipeline("sift+nn")
    f0, f1 = extractor.extract(img0), extractor.extract(img1)
    m = matcher.match(f0, f1)

Family names are accepted as aliases ("aliked" -> "aliked+lightglue"); the
extractor's `name` ("aliked", "xfeat", ...) keys the anchor feature cache
(features/<extractor>.h5), so pipelines sharing an extractor share its cache.
Heavy imports (torch, kornia, the packages) happen only when a pipeline is built.
"""
from __future__ import annotations

import inspect
from pathlib import Path
from typing import Callable

from gsmap.errors import InputError
from gsmap.features.base import Extractor, Matcher

# Chosen by measurement (bench/features.py, bench/results/features.json): on the
# real KITTI traffic drive with LiDAR anchor depth, SIFT + ratio test is the most
# accurate and by far the fastest on 2 CPU cores.
DEFAULT_PIPELINE = "sift+nn"

ALIASES = {
    "aliked": "aliked+lightglue",
    "disk": "disk+lightglue",
    "xfeat": "xfeat+lighterglue",
    "sift": "sift+nn",
    "orb": "orb+bf",
    "superpoint": "superpoint+superglue",
}


def _split(kw: dict, *fns: Callable) -> list[dict]:
    """Route keyword arguments to the builders that accept them; unknown ones are an error."""
    out, used = [], set()
    for fn in fns:
        params = set(inspect.signature(fn).parameters)
        out.append({k: v for k, v in kw.items() if k in params})
        used |= params & set(kw)
    unknown = set(kw) - used
    if unknown:
        allowed = sorted({p for fn in fns for p in inspect.signature(fn).parameters} - {"self", "device", "weights", "max_keypoints"})
        raise InputError(f"unknown option(s) {sorted(unknown)} for this pipeline; it accepts {allowed}")
    return out


def _aliked_lightglue(weights, device, max_keypoints, kw):
    from gsmap.features.lightglue_family import LightGlueMatcher, aliked_extractor

    ek, mk = _split(kw, aliked_extractor, LightGlueMatcher.__init__)
    return aliked_extractor(device, max_keypoints, **ek), LightGlueMatcher("aliked", device, **mk)


def _disk_lightglue(weights, device, max_keypoints, kw):
    from gsmap.features.lightglue_family import LightGlueMatcher, disk_extractor

    ek, mk = _split(kw, disk_extractor, LightGlueMatcher.__init__)
    return disk_extractor(device, max_keypoints, **ek), LightGlueMatcher("disk", device, **mk)


def _xfeat_lighterglue(weights, device, max_keypoints, kw):
    from gsmap.features.xfeat_family import LighterGlueMatcher, XFeatExtractor

    ek, mk = _split(kw, XFeatExtractor.__init__, LighterGlueMatcher.__init__)
    return XFeatExtractor(device, max_keypoints, **ek), LighterGlueMatcher(device, **mk)


def _xfeat_mnn(weights, device, max_keypoints, kw):
    from gsmap.features.xfeat_family import MutualNNMatcher, XFeatExtractor

    ek, mk = _split(kw, XFeatExtractor.__init__, MutualNNMatcher.__init__)
    return XFeatExtractor(device, max_keypoints, **ek), MutualNNMatcher(**mk)


def _sift_nn(weights, device, max_keypoints, kw):
    from gsmap.features.opencv_family import RatioMatcher, SiftExtractor

    ek, mk = _split(kw, SiftExtractor.__init__, RatioMatcher.__init__)
    return SiftExtractor(max_keypoints or 4096, **ek), RatioMatcher(**mk)


def _orb_bf(weights, device, max_keypoints, kw):
    from gsmap.features.opencv_family import HammingMatcher, OrbExtractor

    ek, mk = _split(kw, OrbExtractor.__init__, HammingMatcher.__init__)
    return OrbExtractor(max_keypoints or 4096, **ek), HammingMatcher(**mk)


def _superpoint_superglue(weights, device, max_keypoints, kw):
    from gsmap.features.superglue_family import SuperGlueMatcher, SuperPointExtractor

    ek, mk = _split(kw, SuperPointExtractor.__init__, SuperGlueMatcher.__init__)
    return (SuperPointExtractor(weights, device, max_keypoints, **ek), SuperGlueMatcher(weights, device, **mk))


_BUILDERS = {
    "aliked+lightglue": _aliked_lightglue,
    "disk+lightglue": _disk_lightglue,
    "xfeat+lighterglue": _xfeat_lighterglue,
    "xfeat+mnn": _xfeat_mnn,
    "sift+nn": _sift_nn,
    "orb+bf": _orb_bf,
    "superpoint+superglue": _superpoint_superglue,
}


def available_pipelines() -> list[str]:
    """Every pipeline name get_pipeline accepts (aliases aside)."""
    return list(_BUILDERS)


def resolve_name(name: str) -> str:
    key = name.strip().lower()
    key = ALIASES.get(key, key)
    if key not in _BUILDERS:
        raise InputError(f"unknown feature pipeline {name!r}; choose one of {', '.join(_BUILDERS)} "
                         f"(or a family name: {', '.join(ALIASES)})")
    return key


def get_pipeline(name: str, *, weights: Path | None = None, device: str = "cpu",
                 max_keypoints: int | None = None, **kw) -> tuple[Extractor, Matcher]:
    """Build (extractor, matcher) for a pipeline name such as "xfeat+lighterglue".

    weights: folder with user-supplied weights (superpoint+superglue only).
    max_keypoints: per image (defaults per family: 4096 SIFT/ORB, 2048 XFeat/ALIKED/DISK/SuperPoint).
    kw: family options, e.g. max_side (long image side the network sees), ratio
    (SIFT), filter_threshold (LightGlue), min_cossim (MNN), variant (SuperGlue).
    """
    key = resolve_name(name)
    if max_keypoints is not None and int(max_keypoints) <= 0:
        raise InputError(f"max_keypoints must be positive, got {max_keypoints}")
    return _BUILDERS[key](Path(weights) if weights is not None else None, device,
                          int(max_keypoints) if max_keypoints is not None else None, kw)
