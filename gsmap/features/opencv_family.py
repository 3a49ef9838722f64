"""OpenCV baselines: SIFT (+RootSIFT) with ratio test and mutual check; ORB with Hamming brute force.

Keypoint convention: OpenCV reports pyramid keypoints as `level coordinate *
scale`, which is off by half a pixel of the level for pyramids built with
half-pixel-aligned resizing. SIFT's first octave is the image doubled with
INTER_LINEAR (half-pixel aligned) and the next octaves decimate it, so every
SIFT keypoint sits +0.25 px too far right and down; ORB levels are
INTER_LINEAR resizes by about 1.2^l, so level l is off by about 0.5 (1.2^l - 1)
(exactly: see `orb_to_gsmap`). Both are
corrected here (tests/features/test_conventions.py measures it by flipping).
"""
from __future__ import annotations

import cv2
import numpy as np

from gsmap.features.base import Features, Matches, check_image, resize_for_network, scale_keypoints_back, to_gray

SIFT_OFFSET_PX = 0.25   # OpenCV SIFT bias from its doubled first octave


def _gray_u8(image: np.ndarray) -> np.ndarray:
    g = to_gray(check_image(image))
    return (np.clip(g, 0, 1) * 255.0 + 0.5).astype(np.uint8)


class SiftExtractor:
    """OpenCV SIFT; RootSIFT descriptors (L1-normalise, square root) by default."""

    def __init__(self, max_keypoints: int | None = 4096, rootsift: bool = True, contrast_threshold: float = 0.04,
                 max_side: int | None = None):
        self.name = "sift"
        self.max_keypoints = max_keypoints
        self.rootsift = rootsift
        self.max_side = max_side
        self.config = {"max_keypoints": max_keypoints, "rootsift": rootsift,
                       "contrast_threshold": contrast_threshold, "max_side": max_side}
        self._sift = cv2.SIFT_create(nfeatures=max_keypoints or 0, contrastThreshold=contrast_threshold)

    def extract(self, image: np.ndarray) -> Features:
        image = check_image(image)
        h, w = image.shape[:2]
        small, scale = resize_for_network(image, self.max_side)
        gray = _gray_u8(small)
        kps, desc = self._sift.detectAndCompute(gray, None)
        if not kps:
            return Features(np.zeros((0, 2)), np.zeros((0, 128), np.float32), np.zeros(0), (w, h))
        if self.max_keypoints is not None and len(kps) > self.max_keypoints:
            # OpenCV keeps ties at the cut; keep exactly max_keypoints by response.
            order = np.argsort([-k.response for k in kps], kind="stable")[: self.max_keypoints]
            kps = [kps[i] for i in order]
            desc = desc[order]
        kp = scale_keypoints_back(np.array([k.pt for k in kps], np.float32) - SIFT_OFFSET_PX, scale)
        scores = np.array([k.response for k in kps], np.float32)
        desc = desc.astype(np.float32)
        if self.rootsift:
            desc = np.sqrt(desc / np.maximum(desc.sum(axis=1, keepdims=True), 1e-12))
        else:
            desc = desc / np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12)
        return Features(kp, desc, scores, (w, h))


class RatioMatcher:
    """Nearest neighbour by L2 with Lowe's ratio test and a mutual check.

    confidence = 1 - (d1 / d2), so a match at the ratio threshold 0.8 gets 0.2.
    """

    def __init__(self, ratio: float = 0.8, mutual: bool = True):
        self.name = "nn"
        self.ratio = ratio
        self.mutual = mutual
        self.config = {"ratio": ratio, "mutual": mutual}

    def match(self, f0: Features, f1: Features) -> Matches:
        if len(f0) < 2 or len(f1) < 2:
            return Matches.empty()
        import torch

        # One matrix product for all squared distances (BLAS, all cores) instead of
        # OpenCV's brute-force loops: ~4x faster at 4096 x 4096 SIFT descriptors.
        d0 = torch.from_numpy(np.ascontiguousarray(f0.descriptors, np.float32))
        d1 = torch.from_numpy(np.ascontiguousarray(f1.descriptors, np.float32))
        with torch.no_grad():
            # |a-b|^2 = |a|^2 + |b|^2 - 2ab: per row, ranking by ab - |b|^2/2 suffices, so
            # one in-place broadcast and a reduction along contiguous memory per direction.
            n0 = (d0 * d0).sum(1)
            n1 = (d1 * d1).sum(1)
            S = d0 @ d1.T
            S.sub_(0.5 * n1[None, :])
            top, idx = torch.topk(S, 2, dim=1)
            vals = (n0[:, None] - 2.0 * top).clamp_(min=0.0)
            back = None
            if self.mutual:
                S = d1 @ d0.T
                S.sub_(0.5 * n0[None, :])
                back = S.argmax(dim=1)
        dist = vals.double().sqrt().numpy()
        q = np.arange(len(f0), dtype=np.int64)
        t = idx[:, 0].numpy().astype(np.int64)
        ratio = dist[:, 0] / np.maximum(dist[:, 1], 1e-12)
        ok = ratio < self.ratio
        if self.mutual:
            ok &= back.numpy()[t] == q
        return Matches(q[ok], t[ok], (1.0 - ratio[ok]).astype(np.float32))


def orb_to_gsmap(pt: np.ndarray, level: np.ndarray, scale_factor: float, w: int, h: int) -> np.ndarray:
    """OpenCV ORB keypoints [N,2] (level coordinate * scale_factor^level) -> pixel centres at integers.

    Level l is the image resized (half-pixel aligned) to round(w / sf^l) x
    round(h / sf^l), so its pixel u_l sits at (u_l + 0.5) * w / w_l - 0.5.
    """
    s_nom = scale_factor ** level.astype(np.float64)
    wl = np.rint(w / s_nom)   # cvRound: half to even, as np.rint
    hl = np.rint(h / s_nom)
    u = (pt[:, 0] / s_nom + 0.5) * (w / wl) - 0.5
    v = (pt[:, 1] / s_nom + 0.5) * (h / hl) - 0.5
    return np.stack([u, v], axis=1)


class OrbExtractor:
    """OpenCV ORB (FAST + rBRIEF), 8-level pyramid at scale 1.2."""

    def __init__(self, max_keypoints: int | None = 4096, scale_factor: float = 1.2, n_levels: int = 8,
                 max_side: int | None = None):
        self.name = "orb"
        self.scale_factor = scale_factor
        self.max_side = max_side
        self.config = {"max_keypoints": max_keypoints, "scale_factor": scale_factor, "n_levels": n_levels,
                       "max_side": max_side}
        self._orb = cv2.ORB_create(nfeatures=max_keypoints or 4096, scaleFactor=scale_factor, nlevels=n_levels)

    def extract(self, image: np.ndarray) -> Features:
        image = check_image(image)
        h, w = image.shape[:2]
        small, scale = resize_for_network(image, self.max_side)
        gray = _gray_u8(small)
        kps, desc = self._orb.detectAndCompute(gray, None)
        if not kps:
            return Features(np.zeros((0, 2)), np.zeros((0, 32), np.uint8), np.zeros(0), (w, h))
        kp = orb_to_gsmap(np.array([k.pt for k in kps], np.float64), np.array([k.octave for k in kps]),
                          self.scale_factor, gray.shape[1], gray.shape[0])
        kp = scale_keypoints_back(kp, scale)
        scores = np.array([k.response for k in kps], np.float32)
        return Features(kp, desc.astype(np.uint8), scores, (w, h))


class HammingMatcher:
    """Brute-force Hamming matching with cross-check; confidence = 1 - distance / 256 bits."""

    def __init__(self, max_distance: int = 64):
        self.name = "bf"
        self.max_distance = max_distance
        self.config = {"max_distance": max_distance, "cross_check": True}
        self._bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)

    def match(self, f0: Features, f1: Features) -> Matches:
        if len(f0) == 0 or len(f1) == 0:
            return Matches.empty()
        ms = self._bf.match(np.ascontiguousarray(f0.descriptors, np.uint8), np.ascontiguousarray(f1.descriptors, np.uint8))
        ms = [m for m in ms if m.distance <= self.max_distance]
        bits = 8 * f0.descriptors.shape[1]
        return Matches(
            np.array([m.queryIdx for m in ms], np.int64),
            np.array([m.trainIdx for m in ms], np.int64),
            np.array([1.0 - m.distance / bits for m in ms], np.float32),
        )
