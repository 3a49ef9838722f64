"""The one format every extractor and matcher speaks.

Keypoints are pixel (u, v) = (column, row) with pixel centres at integer
coordinates (KITTI/OpenCV convention, design §3). Every adapter converts its
library's convention to this one, and scales keypoints back to the input image
when it runs the network on a resized copy.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from gsmap.errors import InputError


@dataclass
class Features:
    """Local features of one image."""

    keypoints: np.ndarray      # [N,2] float32 pixel (u,v), centres at integers
    descriptors: np.ndarray    # [N,D] float32 (uint8 for ORB)
    scores: np.ndarray         # [N] float32
    image_size: tuple[int, int]  # (width, height) of the image the keypoints live in

    def __post_init__(self) -> None:
        self.keypoints = np.ascontiguousarray(self.keypoints, dtype=np.float32).reshape(-1, 2)
        n = len(self.keypoints)
        d = np.asarray(self.descriptors)
        if d.dtype != np.uint8:
            d = d.astype(np.float32, copy=False)
        if d.ndim != 2:
            d = d.reshape(n, -1) if n else d.reshape(0, 0)
        self.descriptors = np.ascontiguousarray(d)
        self.scores = np.ascontiguousarray(self.scores, dtype=np.float32).reshape(-1)
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))
        if len(self.scores) != n or len(self.descriptors) != n:
            raise ValueError(
                f"Features: {n} keypoints but {len(self.descriptors)} descriptors and {len(self.scores)} scores"
            )

    def __len__(self) -> int:
        return len(self.keypoints)

    def subset(self, idx: np.ndarray) -> "Features":
        return Features(self.keypoints[idx], self.descriptors[idx], self.scores[idx], self.image_size)


@dataclass
class Matches:
    """Correspondences between features 0 and 1."""

    idx0: np.ndarray           # [M] int64 indices into features 0
    idx1: np.ndarray           # [M] int64 indices into features 1
    confidence: np.ndarray     # [M] float32 in [0,1]

    def __post_init__(self) -> None:
        self.idx0 = np.asarray(self.idx0, dtype=np.int64).reshape(-1)
        self.idx1 = np.asarray(self.idx1, dtype=np.int64).reshape(-1)
        self.confidence = np.clip(np.asarray(self.confidence, dtype=np.float32).reshape(-1), 0.0, 1.0)
        if not (len(self.idx0) == len(self.idx1) == len(self.confidence)):
            raise ValueError("Matches: idx0, idx1 and confidence differ in length")

    def __len__(self) -> int:
        return len(self.idx0)

    @staticmethod
    def empty() -> "Matches":
        return Matches(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32))


@runtime_checkable
class Extractor(Protocol):
    name: str

    def extract(self, image: np.ndarray) -> Features:  # image [H,W,3] float32 RGB in [0,1]
        ...


@runtime_checkable
class Matcher(Protocol):
    name: str

    def match(self, f0: Features, f1: Features) -> Matches:
        ...


def check_image(image: np.ndarray) -> np.ndarray:
    """Validate an image for `extract`: [H,W,3] (or [H,W]) float in [0,1] -> float32 [H,W,3]."""
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 8 or image.shape[1] < 8:
        raise InputError(f"expected an RGB image [H,W,3] of at least 8x8 pixels, got shape {image.shape}")
    if image.dtype == np.uint8:
        return image.astype(np.float32) / 255.0
    return np.ascontiguousarray(image, dtype=np.float32)


def to_gray(image: np.ndarray) -> np.ndarray:
    """RGB [H,W,3] float in [0,1] -> gray [H,W] float32 (ITU-R 601 weights, as OpenCV)."""
    return (image[..., 0] * 0.299 + image[..., 1] * 0.587 + image[..., 2] * 0.114).astype(np.float32)


def resize_for_network(image: np.ndarray, max_side: int | None, multiple: int = 1) -> tuple[np.ndarray, tuple[float, float]]:
    """Downscale so the long side is at most `max_side`, then to a multiple of `multiple`.

    Returns the resized image and (sx, sy) = new size / old size. With pixel
    centres at integers, a keypoint maps back as u = (u' + 0.5) / sx - 0.5.
    """
    h, w = image.shape[:2]
    s = 1.0
    if max_side is not None and max(h, w) > max_side:
        s = max_side / max(h, w)
    nw, nh = int(round(w * s)), int(round(h * s))
    if multiple > 1:
        nw, nh = max(multiple, nw // multiple * multiple), max(multiple, nh // multiple * multiple)
    if (nw, nh) == (w, h):
        return image, (1.0, 1.0)
    interp = cv2.INTER_AREA if nw < w else cv2.INTER_LINEAR
    return cv2.resize(image, (nw, nh), interpolation=interp), (nw / w, nh / h)


def scale_keypoints_back(kp: np.ndarray, scale: tuple[float, float]) -> np.ndarray:
    """Keypoints [N,2] in a resized image (centres at integers) -> original image pixels."""
    if scale == (1.0, 1.0):
        return kp.astype(np.float32)
    s = np.asarray(scale, dtype=np.float64)
    return ((kp.astype(np.float64) + 0.5) / s - 0.5).astype(np.float32)


def mutual_nearest(sim: np.ndarray, min_sim: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Mutual nearest neighbours of a similarity matrix [N0,N1] (higher is better) -> (idx0, idx1)."""
    if sim.shape[0] == 0 or sim.shape[1] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    nn01 = sim.argmax(axis=1)
    nn10 = sim.argmax(axis=0)
    idx0 = np.arange(sim.shape[0])
    ok = nn10[nn01] == idx0
    if min_sim is not None:
        ok &= sim[idx0, nn01] > min_sim
    return idx0[ok], nn01[ok]
