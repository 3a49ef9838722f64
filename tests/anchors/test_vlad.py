"""VLAD: normalisation, determinism, discrimination, PCA-whitening."""
import numpy as np
import pytest

from gsmap.anchors.vlad import (
    VladCodebook, apply_pca, fit_codebook, fit_pca_whitening, vlad, vlad_raw,
)


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    centres = rng.normal(size=(8, 16)).astype(np.float32)
    sets = [centres[rng.integers(0, 8, 200)] + 0.1 * rng.normal(size=(200, 16)).astype(np.float32) for _ in range(6)]
    return sets, fit_codebook(sets, k=8, seed=0)


def test_unit_norm_and_blocks(data):
    sets, cb = data
    v = vlad_raw(sets[0], cb.centroids)
    assert v.shape == (8 * 16,) and v.dtype == np.float32
    assert np.linalg.norm(v) == pytest.approx(1.0, abs=1e-5)
    # intra-normalised before the power law: undoing the signed sqrt gives
    # blocks of equal norm (no centroid dominates)
    u = np.sign(v) * v.astype(np.float64) ** 2
    blocks = np.linalg.norm(u.reshape(8, 16), axis=1)
    nz = blocks[blocks > 0]
    assert np.allclose(nz, nz[0], rtol=1e-4)


def test_identical_sets_identical_vectors_and_order_invariant(data):
    sets, cb = data
    a = vlad_raw(sets[1], cb.centroids)
    b = vlad_raw(sets[1][::-1].copy(), cb.centroids)
    assert np.allclose(a, b, atol=1e-6)
    assert not np.allclose(a, vlad_raw(sets[2], cb.centroids))


def test_empty_set_gives_zeros(data):
    _, cb = data
    v = vlad(np.zeros((0, 16), np.float32), cb)
    assert v.shape == (cb.dim,) and not np.any(v)


def test_dimension_mismatch_refused(data):
    _, cb = data
    with pytest.raises(ValueError, match="dimension"):
        vlad_raw(np.ones((5, 8), np.float32), cb.centroids)


def test_same_place_scores_higher_than_other_place(data):
    sets, cb = data
    rng = np.random.default_rng(1)
    noisy = sets[3][rng.permutation(200)[:150]] + 0.02 * rng.normal(size=(150, 16)).astype(np.float32)
    q = vlad(noisy, cb)
    scores = [float(q @ vlad(s, cb)) for s in sets]
    assert int(np.argmax(scores)) == 3


def test_pca_whitening_reduces_dims_and_keeps_unit_norm(data):
    sets, cb = data
    raw = np.stack([vlad_raw(s, cb.centroids) for s in sets])
    mean, proj = fit_pca_whitening(raw, dim=4)
    assert proj.shape == (4, raw.shape[1])
    y = apply_pca(raw, mean, proj)
    assert np.allclose(np.linalg.norm(y, axis=1), 1.0, atol=1e-5)
    cbw = VladCodebook(cb.centroids, mean, proj)
    assert cbw.dim == 4 and np.allclose(vlad(sets[0], cbw), y[0], atol=1e-5)
    back = VladCodebook.from_tensors(cbw.tensors())
    assert np.allclose(vlad(sets[0], back), y[0], atol=1e-6)


def test_binary_descriptors_are_unpacked():
    rng = np.random.default_rng(2)
    d = rng.integers(0, 256, size=(300, 32), dtype=np.uint8)
    cb = fit_codebook([d], k=4)
    assert cb.centroids.shape == (4, 256)
    assert np.linalg.norm(vlad(d, cb)) == pytest.approx(1.0, abs=1e-5)
