"""Sub-pixel correction of render <-> query matches by normalised cross-correlation.

In render-and-refine the render and the query show nearly the same view, so a
match's true displacement is a few pixels at most, and the pose update is read
from those few pixels. Detectors do not place a keypoint on the same scene point
in two images to that precision: XFeat's keypoints stay on its image grid (shift an
image by 1 px and the matched keypoints move by 0.06 px), and SIFT's and ALIKED's
move with the photometric differences between a photograph and a render. A biased
displacement makes the loop stick near the pose it rendered from (on the highway
drive, XFeat from a 10 cm offset came back 6-10 cm off; with this step 1-5 cm,
then the loop converges). So each match is re-measured on the pixels themselves:
the patch around the query keypoint is searched for in the render within a few
pixels of the matched render keypoint (zero-mean NCC, robust to the render's gain
and offset), and the render keypoint moves to the NCC peak, refined to sub-pixel
by a quadratic through the peak's 3x3 neighbourhood; peaks that are not curved in
every direction (edges, where the position slides along the edge) are dropped.
"""
from __future__ import annotations

import numpy as np


def to_gray(image: np.ndarray) -> np.ndarray:
    """[H,W,3] RGB (float in [0,1] or uint8) -> [H,W] float32 luminance in [0,1]."""
    import cv2

    img = np.asarray(image)
    if img.dtype == np.uint8:
        img = img.astype(np.float32) / 255.0
    img = np.ascontiguousarray(np.clip(img, 0.0, 1.0), dtype=np.float32)
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)


def refine_matches_ncc(gray_q: np.ndarray, gray_r: np.ndarray, kp_q: np.ndarray, kp_r: np.ndarray, *,
                       half: int = 5, search: int = 3, min_ncc: float = 0.6,
                       min_curvature_ratio: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Move each reference keypoint to where the reference image best matches the query
    patch around its query keypoint.

    Args:
        gray_q, gray_r: [Hq,Wq], [Hr,Wr] float32 images (to_gray).
        kp_q, kp_r: [n,2] matched keypoints (x, y), pixel centres at integers.
        half: patch half size ((2 half + 1)^2 pixels); search: integer search radius (px).
        min_ncc: matches whose best correlation is below this are rejected.
        min_curvature_ratio: weakest / strongest curvature of the correlation peak at
            least this (an edge or ridge, where the position slides, is rejected).
    Returns:
        (kp_r refined [n,2] float64, ok [n] bool): ok is False where the peak is weak,
        elongated, or on the border of the search window (the true position may lie
        outside it).
    """
    import cv2

    n = len(kp_q)
    if n == 0:
        return np.zeros((0, 2)), np.zeros(0, bool)
    P, S = 2 * half + 1, 2 * search + 1
    ncc = np.zeros((n, S, S), np.float32)
    textured = np.zeros(n, bool)
    # One bilinear patch pair and one matchTemplate per match: ~20 us each, 25x faster than
    # sampling all search offsets with one vectorised remap (tested at 700 matches).
    for i in range(n):
        patch = cv2.getRectSubPix(gray_q, (P, P), (float(kp_q[i, 0]), float(kp_q[i, 1])))
        if float(patch.std()) < 1e-3:       # flat: any position correlates equally (or NaN)
            continue
        window = cv2.getRectSubPix(gray_r, (P + S - 1, P + S - 1), (float(kp_r[i, 0]), float(kp_r[i, 1])))
        ncc[i] = cv2.matchTemplate(window, patch, cv2.TM_CCOEFF_NORMED)
        textured[i] = True
    ncc = np.nan_to_num(ncc, nan=-1.0)
    best = ncc.reshape(n, -1).argmax(1)
    by, bx = np.divmod(best, S)
    i = np.arange(n)
    peak = ncc.reshape(n, -1)[i, best]
    inner = (bx > 0) & (bx < S - 1) & (by > 0) & (by < S - 1)
    x, y = np.clip(bx, 1, S - 2), np.clip(by, 1, S - 2)
    # quadratic through the 3x3 neighbourhood of the peak: gradient g and Hessian H
    c = ncc[i, y, x]
    gx = 0.5 * (ncc[i, y, x + 1] - ncc[i, y, x - 1])
    gy = 0.5 * (ncc[i, y + 1, x] - ncc[i, y - 1, x])
    hxx = ncc[i, y, x + 1] - 2 * c + ncc[i, y, x - 1]
    hyy = ncc[i, y + 1, x] - 2 * c + ncc[i, y - 1, x]
    hxy = 0.25 * (ncc[i, y + 1, x + 1] - ncc[i, y + 1, x - 1] - ncc[i, y - 1, x + 1] + ncc[i, y - 1, x - 1])
    # A peak must be curved in every direction: along an edge (aperture problem) or on a
    # ridge the position is not determined and the best NCC slides along it.
    tr, det = hxx + hyy, hxx * hyy - hxy * hxy
    disc = np.sqrt(np.maximum(0.25 * tr * tr - det, 0.0))
    lam_weak, lam_strong = 0.5 * tr + disc, 0.5 * tr - disc      # both < 0 at a proper maximum
    curved = (lam_strong < 0) & (lam_weak < min_curvature_ratio * lam_strong)
    safe_det = np.where(curved, det, 1.0)
    fx = np.where(curved, -(hyy * gx - hxy * gy) / safe_det, 0.0)    # vertex: -H^-1 g
    fy = np.where(curved, -(hxx * gy - hxy * gx) / safe_det, 0.0)
    ok = textured & inner & curved & (peak >= min_ncc) & (np.abs(fx) <= 1.0) & (np.abs(fy) <= 1.0)
    out = np.asarray(kp_r, np.float64).copy()
    out[:, 0] += x - search + fx
    out[:, 1] += y - search + fy
    return out, ok
