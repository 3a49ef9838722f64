"""NCC re-measurement of render <-> query matches (gsmap.reloc.refine)."""
import cv2
import numpy as np

from gsmap.reloc.refine import refine_matches_ncc, to_gray


def textured(h=120, w=160, seed=0):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 1, (h, w)).astype(np.float32), (0, 0), 1.5)
    return (img - img.min()) / (img.max() - img.min())


def shifted(img, dx, dy, gain=1.0, offset=0.0):
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    out = cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    return np.clip(out * gain + offset, 0, 1).astype(np.float32)


def grid_points(n=60, seed=1):
    return np.random.default_rng(seed).uniform([20, 20], [140, 100], (n, 2))


def test_recovers_a_subpixel_shift_despite_gain_and_offset():
    q = textured()
    r = shifted(q, 1.3, -0.6, gain=0.8, offset=0.1)    # the render: content moved by (1.3, -0.6) px
    kq = grid_points()
    kr_guess = np.round(kq)                              # grid-locked detector: no displacement seen
    kr, ok = refine_matches_ncc(q, r, kq, kr_guess)
    assert ok.mean() > 0.9
    err = kr[ok] - (kq[ok] + [1.3, -0.6])
    assert np.median(np.abs(err)) < 0.1 and np.abs(err).max() < 0.5, np.abs(err).max()
    assert np.all(np.abs(err.mean(0)) < 0.05)           # no bias towards the guess


def test_flat_weak_and_out_of_window_matches_are_rejected():
    q = textured()
    kq = grid_points(20)
    flat = np.full_like(q, 0.5)
    _, ok = refine_matches_ncc(flat, flat, kq, kq)
    assert not ok.any()                                  # nothing to correlate
    _, ok = refine_matches_ncc(q, textured(seed=5), kq, kq)
    assert ok.mean() < 0.2                               # another image: weak peaks
    far = shifted(q, 6.0, 0.0)                           # beyond the +-3 px search: peak on the border
    _, ok = refine_matches_ncc(q, far, kq, kq, search=3)
    assert ok.mean() < 0.2
    _, ok = refine_matches_ncc(q, far, kq, kq + [5.0, 0.0], search=3)   # a close guess finds it
    assert ok.mean() > 0.9


def test_empty_input_and_gray_conversion():
    kr, ok = refine_matches_ncc(textured(), textured(), np.zeros((0, 2)), np.zeros((0, 2)))
    assert kr.shape == (0, 2) and ok.shape == (0,)
    rgb8 = np.zeros((4, 5, 3), np.uint8)
    rgb8[..., 1] = 255
    g = to_gray(rgb8)
    assert g.shape == (4, 5) and g.dtype == np.float32 and np.allclose(g, 0.587, atol=1e-3)
