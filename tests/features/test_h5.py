"""Feature cache in hloc's HDF5 layout: round trips, nesting, append, refusal of bad files."""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from gsmap.errors import InputError
from gsmap.features import Features, list_features_h5, load_features_h5, save_features_h5


def _feats(n=7, d=16, dtype=np.float32, seed=0):
    rng = np.random.default_rng(seed)
    desc = rng.integers(0, 255, (n, d)).astype(np.uint8) if dtype == np.uint8 else rng.normal(size=(n, d)).astype(dtype)
    return Features(rng.uniform(0, 100, (n, 2)), desc, rng.uniform(0, 1, n), (120, 80))


def test_round_trip_hloc_layout_and_nested_names(tmp_path):
    p = tmp_path / "features" / "sift.h5"
    a, b = _feats(seed=1), _feats(5, 32, np.uint8, seed=2)
    save_features_h5(p, {"anchor_0001": a, "seq/0002.png": b})
    assert list_features_h5(p) == ["anchor_0001", "seq/0002.png"]
    with h5py.File(p, "r") as f:
        assert isinstance(f["seq"], h5py.Group)                  # '/' nests, as in hloc
        assert f["anchor_0001/descriptors"].shape == (16, 7)      # hloc stores D x N
        assert f["anchor_0001/keypoints"].shape == (7, 2)
        assert list(f["anchor_0001/image_size"][()]) == [120, 80]
    ra, rb = load_features_h5(p, "anchor_0001"), load_features_h5(p, "seq/0002.png")
    assert np.array_equal(ra.keypoints, a.keypoints) and np.array_equal(ra.descriptors, a.descriptors)
    assert np.array_equal(ra.scores, a.scores) and ra.image_size == (120, 80)
    assert rb.descriptors.dtype == np.uint8 and np.array_equal(rb.descriptors, b.descriptors)
    assert not [x for x in p.parent.iterdir() if x.name != "sift.h5"]   # no temp files left


def test_append_overwrite_and_replace(tmp_path):
    p = tmp_path / "x.h5"
    save_features_h5(p, {"a": _feats(seed=1)})
    save_features_h5(p, {"b": _feats(seed=2)})
    assert list_features_h5(p) == ["a", "b"]
    with pytest.raises(InputError, match="already present"):
        save_features_h5(p, {"a": _feats(seed=3)})
    assert np.array_equal(load_features_h5(p, "a").keypoints, _feats(seed=1).keypoints)   # untouched
    save_features_h5(p, {"a": _feats(3, seed=3)}, overwrite=True)
    assert len(load_features_h5(p, "a")) == 3 and list_features_h5(p) == ["a", "b"]
    save_features_h5(p, {"c": _feats(seed=4)}, replace_file=True)
    assert list_features_h5(p) == ["c"]


def test_empty_features_round_trip(tmp_path):
    p = tmp_path / "e.h5"
    save_features_h5(p, {"none": Features(np.zeros((0, 2)), np.zeros((0, 128), np.float32), np.zeros(0), (10, 10))})
    f = load_features_h5(p, "none")
    assert len(f) == 0 and f.descriptors.shape == (0, 128)


def _write_raw(p, **datasets):
    with h5py.File(p, "w") as f:
        g = f.create_group("img")
        for k, v in datasets.items():
            g.create_dataset(k, data=v)


GOOD = dict(keypoints=np.zeros((4, 2), np.float32), descriptors=np.zeros((8, 4), np.float32),
            scores=np.zeros(4, np.float32), image_size=np.array([10, 10]))


@pytest.mark.parametrize("change,msg", [
    (dict(keypoints=np.zeros((4, 3), np.float32)), "keypoints"),
    (dict(keypoints=np.zeros((4, 2), np.int32)), "keypoints"),
    (dict(descriptors=np.zeros((4, 8), np.float32)), "descriptors"),
    (dict(scores=np.zeros(3, np.float32)), "scores"),
    (dict(image_size=np.array([10, 10, 3])), "image_size"),
    (dict(image_size=np.array([0, 10])), "image_size"),
])
def test_bad_groups_are_refused_with_file_and_group(tmp_path, change, msg):
    p = tmp_path / "bad.h5"
    _write_raw(p, **{**GOOD, **change})
    with pytest.raises(InputError, match=msg) as e:
        load_features_h5(p, "img")
    assert "bad.h5" in e.value.line() and "'img'" in e.value.line()


def test_missing_file_group_and_dataset(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_features_h5(tmp_path / "nope.h5", "a")
    p = tmp_path / "ok.h5"
    _write_raw(p, **{k: v for k, v in GOOD.items() if k != "scores"})
    with pytest.raises(InputError, match="missing"):
        load_features_h5(p, "img")
    with pytest.raises(InputError, match="no feature group"):
        load_features_h5(p, "other")
    (tmp_path / "junk.h5").write_bytes(b"junk")
    with pytest.raises(InputError, match="HDF5"):
        list_features_h5(tmp_path / "junk.h5")
