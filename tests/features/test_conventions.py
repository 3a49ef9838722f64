"""Keypoint conventions: pixel centres at integers for the OpenCV detectors and the resize helpers."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from gsmap.features.base import resize_for_network, scale_keypoints_back
from gsmap.features.opencv_family import OrbExtractor, SiftExtractor, orb_to_gsmap


def _flip_bias(extract, img):
    """A detector reporting u + b shows up as b = (u - flipped-back u) / 2 (independent of content)."""
    H, W = img.shape[:2]
    f0 = extract(img)
    f1 = extract(np.ascontiguousarray(img[::-1, ::-1]))
    back = np.stack([W - 1 - f1.keypoints[:, 0], H - 1 - f1.keypoints[:, 1]], 1)
    d, j = cKDTree(back).query(f0.keypoints)
    ok = d < 1.0
    assert ok.sum() > 50
    return np.median(f0.keypoints[ok] - back[j[ok]], axis=0) / 2


@pytest.mark.parametrize("make", [lambda: SiftExtractor(1024), lambda: OrbExtractor(2048)])
def test_opencv_detectors_have_no_half_pixel_bias(make_texture, make):
    img = make_texture(240, 320, seed=11)
    b = _flip_bias(make().extract, img)
    assert np.all(np.abs(b) < 0.05), b


def test_uncorrected_sift_would_be_biased(make_texture, monkeypatch):
    import gsmap.features.opencv_family as of

    monkeypatch.setattr(of, "SIFT_OFFSET_PX", 0.0)
    b = _flip_bias(SiftExtractor(1024).extract, make_texture(240, 320, seed=11))
    assert np.all(np.abs(b - 0.25) < 0.05), b


def test_orb_level_mapping_is_exact():
    # level l is resized to round(w / 1.2^l); its pixel centre u_l lands at (u_l + .5) * w / w_l - .5
    pt_level = np.array([[10.0, 20.0]])
    for lvl in range(8):
        s = 1.2 ** lvl
        wl, hl = np.rint(375 / s), np.rint(1242 / s)
        out = orb_to_gsmap(pt_level * s, np.array([lvl]), 1.2, 375, 1242)
        assert np.allclose(out, [[(10.5) * 375 / wl - 0.5, (20.5) * 1242 / hl - 0.5]])


@pytest.mark.parametrize("max_side,multiple", [(200, 1), (256, 32), (None, 32)])
def test_resize_and_scale_back_keep_a_blob_in_place(max_side, multiple):
    h, w = 300, 500
    u0, v0 = 321.3, 140.7
    uu, vv = np.meshgrid(np.arange(w), np.arange(h))
    blob = np.exp(-((uu - u0) ** 2 + (vv - v0) ** 2) / (2 * 6.0 ** 2)).astype(np.float32)
    img = np.repeat(blob[:, :, None], 3, 2)
    small, scale = resize_for_network(img, max_side, multiple)
    sh, sw = small.shape[:2]
    if multiple > 1:
        assert sh % multiple == 0 and sw % multiple == 0
    if max_side:
        assert max(sh, sw) <= max_side
    g = small[:, :, 0]
    su, sv = np.meshgrid(np.arange(sw), np.arange(sh))
    c = np.array([[np.sum(g * su) / g.sum(), np.sum(g * sv) / g.sum()]])
    back = scale_keypoints_back(c, scale)
    assert np.allclose(back, [[u0, v0]], atol=0.05), back


@pytest.mark.parametrize("make", [lambda: SiftExtractor(1024, max_side=240), lambda: OrbExtractor(2048, max_side=240)])
def test_opencv_detectors_on_a_downscaled_copy_map_back(make_texture, make):
    # image 480x320 seen at 240x160: full-image keypoints = 2 x small-image keypoints + 0.5
    small = make_texture(160, 240, seed=12)
    big = cv2.resize(small, (480, 320), interpolation=cv2.INTER_LINEAR)
    fb = make().extract(big)
    ex_small = make()
    ex_small.max_side = None
    fs = ex_small.extract(small)
    d, j = cKDTree(fb.keypoints).query(2 * fs.keypoints + 0.5)
    ok = d < 1.0
    assert ok.mean() > 0.5 and fb.image_size == (480, 320)
    assert np.all(np.abs(np.median(fb.keypoints[j[ok]] - (2 * fs.keypoints[ok] + 0.5), axis=0)) < 0.1)
