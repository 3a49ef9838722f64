"""Guided matching of a render to its query.

A render at the current pose estimate shows the query's view to within a few
pixels, so a keypoint's match lies near the same image position: mutual nearest
neighbours by descriptor similarity among the pairs closer than a radius do the
work of a learned matcher there (LighterGlue took ~200 ms per render iteration on
the two cores at 2048 keypoints; this takes a few ms) and cannot pair far-apart
look-alikes.
"""
from __future__ import annotations

import numpy as np

from gsmap.features.base import Features, Matches, mutual_nearest


def _unit(d: np.ndarray) -> np.ndarray:
    d = np.asarray(d, np.float32)
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


def guided_match(f_query: Features, f_render: Features, radius_px: float, min_sim: float = 0.8,
                 scale_render_to_query: tuple[float, float] = (1.0, 1.0)) -> Matches:
    """Mutual nearest neighbours on cosine similarity of the descriptors, among the
    keypoint pairs within `radius_px` of each other (render keypoints mapped to the
    query's pixels by `scale_render_to_query` (sx, sy) when the render is smaller).
    Float descriptors only (binary ORB descriptors have no cosine). Confidence =
    the similarity."""
    if f_query.descriptors.dtype == np.uint8 or f_render.descriptors.dtype == np.uint8:
        raise ValueError("guided_match needs float descriptors (not ORB's binary ones)")
    if len(f_query) == 0 or len(f_render) == 0:
        return Matches.empty()
    sim = _unit(f_query.descriptors) @ _unit(f_render.descriptors).T          # [Nq,Nr]
    kr = (f_render.keypoints + 0.5) * np.asarray(scale_render_to_query, np.float32) - 0.5
    d2 = ((f_query.keypoints[:, None, :] - kr[None, :, :]) ** 2).sum(-1)
    sim[d2 > radius_px * radius_px] = -1.0
    idx0, idx1 = mutual_nearest(sim, min_sim)
    return Matches(idx0, idx1, sim[idx0, idx1])
