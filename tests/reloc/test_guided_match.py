"""Guided matching of a render to its query (gsmap.reloc.guided)."""
import numpy as np
import pytest

from gsmap.features.base import Features
from gsmap.reloc.guided import guided_match


def feats(kp, desc):
    return Features(np.asarray(kp, np.float32), np.asarray(desc, np.float32), np.ones(len(kp)), (100, 50))


def test_pairs_within_the_radius_by_descriptor_and_never_far_look_alikes():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(4, 16))
    q = feats([[10, 10], [30, 10], [50, 20], [80, 40]], d)
    # render: the same points shifted by (2, 1) px, plus a look-alike of point 0 far away
    r = feats([[12, 11], [32, 11], [52, 21], [82, 41], [70, 5]], np.vstack([d, d[0]]))
    m = guided_match(q, r, radius_px=5.0)
    assert sorted(zip(m.idx0.tolist(), m.idx1.tolist())) == [(0, 0), (1, 1), (2, 2), (3, 3)]
    assert np.allclose(m.confidence, 1.0, atol=1e-5)
    # with a radius too small for the shift nothing pairs; a dissimilar descriptor is refused
    assert len(guided_match(q, r, radius_px=1.0)) == 0
    r2 = feats([[12, 11]], -d[:1])
    assert len(guided_match(q, r2, radius_px=5.0)) == 0


def test_a_smaller_render_is_compared_in_query_pixels_and_binary_descriptors_are_refused():
    d = np.eye(3, 8)
    q = feats([[20, 10], [60, 30], [90, 44]], d)
    r = feats([[9.5, 4.5], [29.5, 14.5], [44.5, 21.5]], d)      # the query at half size: (x + 0.5) / 2 - 0.5
    m = guided_match(q, r, radius_px=1.0, scale_render_to_query=(2.0, 2.0))
    assert m.idx0.tolist() == [0, 1, 2] and m.idx1.tolist() == [0, 1, 2]
    orb = Features(np.zeros((1, 2)), np.zeros((1, 32), np.uint8), np.ones(1), (10, 10))
    with pytest.raises(ValueError, match="float descriptors"):
        guided_match(orb, orb, radius_px=3.0)
    assert len(guided_match(feats(np.zeros((0, 2)), np.zeros((0, 8))), q, radius_px=3.0)) == 0
