"""Anchor features on disk: the final hloc-layout HDF5 files (through
gsmap.features' own reader and writer) and the per-anchor staging files a bake
writes while it runs (safetensors, atomic), so a killed bake loses no work.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gsmap.errors import InputError
from gsmap.io.atomic import atomic_path, atomic_write_bytes


def write_staged(path: str | Path, feats) -> Path:
    """One anchor's Features -> safetensors, atomically."""
    from safetensors.numpy import save

    t = {
        "keypoints": np.ascontiguousarray(feats.keypoints, np.float32),
        "descriptors": np.ascontiguousarray(feats.descriptors),
        "scores": np.ascontiguousarray(feats.scores, np.float32),
        "image_size": np.asarray(feats.image_size, np.int64),
    }
    return atomic_write_bytes(path, save(t))


def read_staged(path: str | Path):
    from safetensors.numpy import load_file

    from gsmap.features import Features

    try:
        t = load_file(str(path))
        return Features(t["keypoints"], t["descriptors"], t["scores"], tuple(int(v) for v in t["image_size"]))
    except Exception as e:
        raise InputError(f"unreadable staged features ({str(e).splitlines()[0][:100]})", path) from None


def write_features_file(path: str | Path, items) -> Path:
    """(anchor name, Features) pairs -> one hloc-layout HDF5, atomically, streamed
    (one anchor in memory at a time), groups written by gsmap.features.h5 itself."""
    import h5py

    from gsmap.features.h5 import _check_name, _write_group

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            for name, feats in items:
                _write_group(f, _check_name(name), feats)
    return Path(path)


def read_features(path: str | Path, name: str):
    from gsmap.features import load_features_h5

    return load_features_h5(path, name)


def list_features(path: str | Path) -> list[str]:
    from gsmap.features import list_features_h5

    return list(list_features_h5(path))
