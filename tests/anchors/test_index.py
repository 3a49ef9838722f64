"""faiss index top-k against brute force, auto kind, storage, prior-radius restriction."""
import numpy as np
import pytest

from gsmap.anchors import index as ix


def unit(x):
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


@pytest.fixture(scope="module")
def vecs():
    rng = np.random.default_rng(0)
    return unit(rng.normal(size=(3000, 32)))


def brute(X, q, k):
    s = X @ q
    o = np.argsort(-s, kind="stable")[:k]
    return o, s[o]


def test_flat_equals_brute_force(vecs):
    index = ix.build_index(vecs, "flat")
    rng = np.random.default_rng(1)
    for q in unit(rng.normal(size=(10, 32))):
        ids, s = ix.search(index, q, 5)
        bi, bs = brute(vecs, q, 5)
        assert list(ids) == list(bi)
        assert np.allclose(s, bs, atol=1e-5)


def test_hnsw_recall_on_near_duplicates(vecs):
    index = ix.build_index(vecs, "hnsw")
    assert ix.index_kind(index) == "hnsw"
    rng = np.random.default_rng(2)
    targets = rng.choice(len(vecs), 100, replace=False)
    q = unit(vecs[targets] + 0.05 * rng.normal(size=(100, 32)))
    hits = sum(int(ix.search(index, qq, 1)[0][0] == brute(vecs, qq, 1)[0][0]) for qq in q)
    assert hits >= 98


def test_auto_kind_by_size():
    assert ix.index_kind_for(100) == "flat"
    assert ix.index_kind_for(ix.AUTO_FLAT_MAX) == "flat"
    assert ix.index_kind_for(ix.AUTO_FLAT_MAX + 1) == "ivf"
    assert ix.index_kind_for(10, "hnsw") == "hnsw"
    with pytest.raises(ValueError):
        ix.index_kind_for(10, "lsh")


def test_ivf_recall_on_near_duplicates(vecs):
    index = ix.build_index(vecs, "ivf")
    assert ix.index_kind(index) == "ivf" and index.nprobe == min(ix.IVF_NPROBE, index.nlist)
    rng = np.random.default_rng(4)
    targets = rng.choice(len(vecs), 100, replace=False)
    q = unit(vecs[targets] + 0.03 * rng.normal(size=(100, 32)))
    hits = sum(int(ix.search(index, qq, 1)[0][0] == brute(vecs, qq, 1)[0][0]) for qq in q)
    assert hits >= 95


def test_write_read_round_trip(tmp_path, vecs):
    for kind in ("flat", "ivf", "hnsw"):
        index = ix.build_index(vecs[:500], kind)
        p = ix.write_index(index, tmp_path / f"{kind}.faiss")
        back = ix.read_index(p)
        assert back.ntotal == 500 and ix.index_kind(back) == kind
        assert list(ix.search(back, vecs[7], 3)[0]) == list(ix.search(index, vecs[7], 3)[0])
        assert not list(tmp_path.glob(".*tmp*"))


def test_k_larger_than_library(vecs):
    index = ix.build_index(vecs[:3], "flat")
    ids, s = ix.search(index, vecs[0], 10)
    assert sorted(ids) == [0, 1, 2] and ids[0] == 0


def test_prior_radius_restricts_to_anchors_nearby(vecs):
    rng = np.random.default_rng(3)
    centres = rng.uniform(-100, 100, size=(len(vecs), 3))
    pos = ix.PositionIndex(centres)
    prior, radius = np.array([10.0, 0.0, -5.0]), 30.0
    inside = pos.within(prior, radius)
    assert np.array_equal(inside, np.nonzero(np.linalg.norm(centres - prior, axis=1) <= radius)[0])
    q = vecs[int(inside[0])]
    ids, s = ix.search_subset(vecs, inside, q, 5)
    assert ids[0] == inside[0] and set(ids) <= set(inside)
    # equals brute force over the subset
    bi, bs = brute(vecs[inside], q, 5)
    assert list(ids) == list(inside[bi]) and np.allclose(s, bs, atol=1e-5)
    assert len(ix.search_subset(vecs, pos.within([1e4, 0, 0], 1.0), q, 5)[0]) == 0
