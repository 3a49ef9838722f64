"""Synthetic test images for the feature tests (no shared data needed)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest


def texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    """A piecewise-constant scene of random rectangles and ellipses, lightly blurred: float32 RGB [h,w,3]."""
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), 0.5, np.float32)
    for _ in range(int(h * w / 300)):
        col = tuple(float(c) for c in rng.uniform(0, 1, 3))
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        a, b = int(rng.integers(3, 18)), int(rng.integers(3, 18))
        if rng.uniform() < 0.5:
            cv2.rectangle(img, (x, y), (x + a, y + b), col, -1)
        else:
            cv2.ellipse(img, (x, y), (a, b), float(rng.uniform(0, 180)), 0, 360, col, -1)
    img = cv2.GaussianBlur(img, (0, 0), 0.7)
    return np.clip(img + rng.normal(0, 0.01, img.shape).astype(np.float32), 0, 1)


SHIFT = (6, 4)   # (du, dv): a scene point at (u, v) in image 0 is at (u - 6, v - 4) in image 1


@pytest.fixture(scope="session")
def shifted_pair():
    h, w = 160, 224
    big = texture(h + 10, w + 10, seed=3)
    du, dv = SHIFT
    return big[:h, :w].copy(), big[dv:dv + h, du:du + w].copy(), np.array(SHIFT, np.float32)


@pytest.fixture(scope="session")
def make_texture():
    return texture
