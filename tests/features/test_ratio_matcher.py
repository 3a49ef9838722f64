"""The SIFT ratio-test matcher against a direct computation of all distances."""
import numpy as np

from gsmap.features.base import Features
from gsmap.features.opencv_family import RatioMatcher


def _f(desc):
    return Features(np.zeros((len(desc), 2), np.float32), desc, np.ones(len(desc), np.float32), (10, 10))


def test_ratio_matcher_equals_exhaustive_search():
    rng = np.random.default_rng(3)
    a = rng.uniform(0, 100, (300, 128)).astype(np.float32)
    b = np.concatenate([a[:150] + rng.normal(0, 4, (150, 128)).astype(np.float32),
                        rng.uniform(0, 100, (200, 128)).astype(np.float32)])
    rng.shuffle(b)
    D = np.linalg.norm(a[:, None, :].astype(np.float64) - b[None, :, :], axis=2)
    order = np.argsort(D, axis=1)
    nn, d1, d2 = order[:, 0], D[np.arange(len(a)), order[:, 0]], D[np.arange(len(a)), order[:, 1]]
    mutual = D.argmin(axis=0)[nn] == np.arange(len(a))
    keep = (d1 / d2 < 0.8) & mutual
    m = RatioMatcher(ratio=0.8).match(_f(a), _f(b))
    np.testing.assert_array_equal(m.idx0, np.nonzero(keep)[0])
    np.testing.assert_array_equal(m.idx1, nn[keep])
    np.testing.assert_allclose(m.confidence, 1 - d1[keep] / d2[keep], atol=1e-4)
    assert len(m.idx0) >= 140
