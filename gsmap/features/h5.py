"""Feature cache in hloc's HDF5 layout.

One group per image name; a name with '/' becomes nested groups (as hloc).
Each group holds
    keypoints    [N,2]  float32, pixel centres at integers (hloc's convention too)
    descriptors  [D,N]  float32 (uint8 for ORB) -- hloc stores D x N
    scores       [N]    float32
    image_size   [2]    int (width, height)
Every write is atomic: a new file is written under a temp name and renamed;
adding groups to an existing file copies it, adds, and renames.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np

from gsmap.errors import InputError
from gsmap.features.base import Features
from gsmap.io.atomic import atomic_path

_KEYS = ("keypoints", "descriptors", "scores", "image_size")


def _check_name(name: str) -> str:
    n = str(name).strip("/")
    if not n or any(part in ("", ".", "..") for part in n.split("/")):
        raise InputError(f"invalid feature group name {name!r}")
    return n


def _write_group(f: h5py.File, name: str, feats: Features) -> None:
    g = f.create_group(name)
    g.create_dataset("keypoints", data=np.asarray(feats.keypoints, np.float32))
    desc = feats.descriptors if feats.descriptors.dtype == np.uint8 else feats.descriptors.astype(np.float32)
    g.create_dataset("descriptors", data=np.ascontiguousarray(desc.T))
    g.create_dataset("scores", data=np.asarray(feats.scores, np.float32))
    g.create_dataset("image_size", data=np.asarray(feats.image_size, np.int64))


def save_features_h5(path: str | Path, features_by_name: dict[str, Features], *, overwrite: bool = False,
                     replace_file: bool = False) -> Path:
    """Write features to `path`, adding them to an existing file.

    A name already in the file is an InputError unless `overwrite`, which
    replaces those groups; `replace_file` starts a new file instead of adding.
    """
    path = Path(path)
    names = {_check_name(k): v for k, v in features_by_name.items()}
    for n, ft in names.items():
        if not isinstance(ft, Features):
            raise TypeError(f"features for {n!r} must be Features, got {type(ft).__name__}")
    existing = path.is_file() and not replace_file
    if existing:
        clash = [n for n in names if n in set(list_features_h5(path))]
        if clash and not overwrite:
            raise InputError(f"feature groups already present: {clash[:5]}{' ...' if len(clash) > 5 else ''}",
                             path, "pass overwrite=True (or --overwrite) to replace them")
    with atomic_path(path) as tmp:
        if existing:
            shutil.copyfile(path, tmp)
        with h5py.File(tmp, "a" if existing else "w") as f:
            for n, ft in names.items():
                if n in f:
                    del f[n]
                _write_group(f, n, ft)
    return path


def _open(path: Path) -> h5py.File:
    if not path.is_file():
        raise InputError("feature file not found", path)
    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise InputError(f"not a readable HDF5 feature file ({e})", path) from e


def list_features_h5(path: str | Path) -> list[str]:
    """Names of all feature groups (groups holding 'keypoints'), sorted."""
    path = Path(path)
    names: list[str] = []
    with _open(path) as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Group) and "keypoints" in obj:
                names.append(name)
        f.visititems(visit)
    return sorted(names)


def load_features_h5(path: str | Path, name: str) -> Features:
    """Read one group, refusing wrong shapes and dtypes with the file and group named."""
    path = Path(path)
    name = _check_name(name)
    with _open(path) as f:
        if name not in f or not isinstance(f[name], h5py.Group):
            raise InputError(f"no feature group {name!r}", path)
        g = f[name]

        def bad(what: str):
            return InputError(f"group {name!r}: {what}", path, "re-extract the features (bake-anchors --overwrite)")

        missing = [k for k in _KEYS if k not in g]
        if missing:
            raise bad(f"missing dataset(s) {missing}")
        kp, desc, sc, size = (g[k][()] for k in _KEYS)
    if kp.ndim != 2 or kp.shape[1] != 2 or kp.dtype.kind != "f":
        raise bad(f"keypoints must be float [N,2], got {kp.dtype} {kp.shape}")
    n = kp.shape[0]
    if desc.ndim != 2 or desc.shape[1] != n or desc.dtype not in (np.float32, np.float16, np.float64, np.uint8):
        raise bad(f"descriptors must be [D,{n}] float or uint8, got {desc.dtype} {desc.shape}")
    if sc.ndim != 1 or sc.shape[0] != n or sc.dtype.kind != "f":
        raise bad(f"scores must be float [{n}], got {sc.dtype} {sc.shape}")
    if size.shape != (2,) or size.dtype.kind not in "iuf" or np.any(np.asarray(size) <= 0):
        raise bad(f"image_size must be 2 positive numbers (w,h), got {size!r}")
    if not (np.all(np.isfinite(kp)) and np.all(np.isfinite(sc))):
        raise bad("non-finite keypoints or scores")
    d = desc.T if desc.dtype == np.uint8 else desc.T.astype(np.float32)
    return Features(kp.astype(np.float32), d, sc.astype(np.float32), (int(size[0]), int(size[1])))
