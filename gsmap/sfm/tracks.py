"""Tracks from pairwise matches: connected components of the (image, keypoint) graph."""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


def build_tracks(num_keypoints: list[int], matches: list[tuple[int, int, np.ndarray, np.ndarray]]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Union-find over pairwise matches.

    num_keypoints: keypoints per image; matches: (image i, image j, kp idx in i [M], kp idx in j [M]).
    Returns flat observations (obs_point [T], obs_image [T], obs_kp [T]) of the tracks
    with at least 2 observations. A component that holds two keypoints of the same
    image is inconsistent (a repeated structure or a bad match chain) and dropped,
    as keeping either keypoint would be a guess.
    """
    offsets = np.concatenate([[0], np.cumsum(num_keypoints)]).astype(np.int64)
    n = int(offsets[-1])
    empty = (np.zeros(0, np.int64),) * 3
    if n == 0 or not matches:
        return empty
    a = np.concatenate([offsets[i] + np.asarray(m0, np.int64) for i, _, m0, _ in matches])
    b = np.concatenate([offsets[j] + np.asarray(m1, np.int64) for _, j, _, m1 in matches])
    if len(a) == 0:
        return empty
    g = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(n, n))
    _, label = connected_components(g, directed=False)
    used = np.unique(np.concatenate([a, b]))
    lab = label[used]
    image = np.searchsorted(offsets, used, side="right") - 1
    kp = used - offsets[image]
    size = np.bincount(lab)
    # components with a repeated image: count distinct (label, image) pairs
    distinct = np.bincount(np.unique(lab * (len(num_keypoints) + 1) + image) // (len(num_keypoints) + 1),
                           minlength=len(size))
    good = (size >= 2) & (distinct == size)
    keep = good[lab]
    _, point = np.unique(lab[keep], return_inverse=True)
    return point.astype(np.int64), image[keep].astype(np.int64), kp[keep].astype(np.int64)
