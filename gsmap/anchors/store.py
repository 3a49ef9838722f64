"""The anchor library on disk (MAP/anchors/) and its reader, `AnchorLibrary`.

Layout (design §6):
    anchors.json                 manifest (schemas/anchors.schema.json), written last
    config.json                  the resolved AnchorConfig of the bake
    rgb/<name>.png               uint8 RGB render
    depth/<name>.exr             float32 z-depth, +inf where the map is empty
    alpha/<name>.png             uint8 accumulated opacity
    features/<extractor>.h5      hloc layout: one group per anchor name
    index/<descriptor>.safetensors  global descriptors [N,D] (manifest order) + codebook
    index/<descriptor>.faiss     faiss index over those descriptors

Every file carries a sha256 in the manifest. The loader checks the schema, the
names and paths (no '/', '..' or links out of the folder) at once, verifies the
index files at once and each per-anchor or feature file the first time it is
read, and refuses anything that does not match with a one-line InputError.
"""
from __future__ import annotations

import json
import re
import threading
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from gsmap.errors import InputError
from gsmap.io.atomic import sha256_file
from gsmap.io.safety import safe_child
from gsmap.io.schema import check_schema_version, validate

SCHEMA_VERSION = 1
ANCHOR_DIR = "anchors"
MANIFEST = "anchors.json"
NAME_RE = re.compile(r"^[A-Za-z0-9_+\-.]{1,128}$")


def check_name(name: str, where: str | Path | None = None) -> str:
    """Anchor, extractor and descriptor names become file names: refuse '/', '..' and odd characters."""
    if not isinstance(name, str) or not NAME_RE.match(name) or ".." in name or name in (".",):
        raise InputError(f"unsafe name {name!r} (allowed: letters, digits, _ + - ., no '/' or '..')", where)
    return name


def extractor_of(pipeline: str) -> str:
    """'aliked+lightglue' -> 'aliked' (the part that names features/<extractor>.h5)."""
    return check_name(pipeline.split("+", 1)[0].strip())


def anchor_dir(map_dir: str | Path) -> Path:
    return Path(map_dir) / ANCHOR_DIR


@dataclass(frozen=True)
class AnchorEntry:
    """One anchor of the library."""

    name: str
    T_world_cam: np.ndarray      # [4,4] camera-to-world
    K: np.ndarray                # [3,3]
    width: int
    height: int
    source_frame: int
    offset: dict                 # {"lateral_m": float, "yaw_deg": float}

    @property
    def centre(self) -> np.ndarray:
        return self.T_world_cam[:3, 3]


def map_fingerprint(map_manifest: dict) -> str:
    """Identity of the map the anchors were rendered from: sha256 over its node files' hashes."""
    import hashlib

    parts = sorted(f"{n['name']}:{n['sha256']}" for n in map_manifest.get("nodes", []))
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def file_entry(root: Path, rel: str) -> dict:
    return {"path": rel, "sha256": sha256_file(root / rel)}


def read_manifest(map_dir: str | Path) -> dict:
    """Parse and validate MAP/anchors/anchors.json (version, schema, names, paths)."""
    root = anchor_dir(map_dir)
    mpath = root / MANIFEST
    if not mpath.is_file():
        raise InputError("no anchor library: anchors/anchors.json is missing", Path(map_dir),
                         hint="run `gsmap bake-anchors MAP` first")
    try:
        m = json.loads(mpath.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise InputError("anchors.json is not UTF-8 text", mpath) from None
    except json.JSONDecodeError as e:
        raise InputError(f"anchors.json is not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})", mpath) from None
    except RecursionError:
        raise InputError("anchors.json is nested too deeply", mpath) from None
    check_schema_version(m, SCHEMA_VERSION, mpath)
    validate(m, "anchors", mpath)
    seen: set[str] = set()
    for i, a in enumerate(m["anchors"]):
        check_name(a["name"], mpath)
        if a["name"] in seen:
            raise InputError(f"duplicate anchor name {a['name']!r} at $.anchors[{i}]", mpath)
        seen.add(a["name"])
        for kind in ("rgb", "depth", "alpha"):
            safe_child(root, a["files"][kind]["path"], manifest=mpath, must_exist=False)
    for ex, f in m["features"].items():
        check_name(ex, mpath)
        safe_child(root, f["path"], manifest=mpath, must_exist=False)
    for name, ix in m["index"].items():
        check_name(name, mpath)
        for f in ix["files"].values():
            safe_child(root, f["path"], manifest=mpath, must_exist=False)
    return m


class AnchorLibrary:
    """Read access to a baked anchor library (what `locate` uses)."""

    def __init__(self, map_dir: Path, manifest: dict):
        self.map_dir = Path(map_dir)
        self.root = anchor_dir(map_dir)
        self.manifest = manifest
        self.mpath = self.root / MANIFEST
        self.anchors: list[AnchorEntry] = [
            AnchorEntry(a["name"], np.asarray(a["T_world_cam"], np.float64), np.asarray(a["K"], np.float64),
                        int(a["width"]), int(a["height"]), int(a["source_frame"]), dict(a["offset"]))
            for a in manifest["anchors"]
        ]
        self._by_name = {a.name: i for i, a in enumerate(self.anchors)}
        self._verified: set[str] = set()
        self._vlock = threading.Lock()
        self._indexes: dict[str, dict[str, Any]] = {}
        self._axes: np.ndarray | None = None
        from gsmap.anchors.index import PositionIndex

        self.positions = PositionIndex(np.array([a.centre for a in self.anchors]).reshape(-1, 3))
        self.default_descriptor = manifest["default_descriptor"]
        self.default_extractor = manifest["default_extractor"]
        self._depth_cache = lru_cache(maxsize=64)(self._read_depth)
        self._features_cache = lru_cache(maxsize=256)(self._read_features)

    # -- loading and verification ----------------------------------------------
    @classmethod
    def load(cls, map_dir: str | Path, *, check_map: bool = True) -> "AnchorLibrary":
        """Open MAP/anchors/. Verifies the manifest and the default index now; other
        files on first use. With `check_map`, refuses anchors rendered from another map."""
        m = read_manifest(map_dir)
        lib = cls(Path(map_dir), m)
        if check_map:
            mj = Path(map_dir) / "map.json"
            if mj.is_file():
                from gsmap.io.map_store import read_manifest as read_map_manifest

                if map_fingerprint(read_map_manifest(map_dir)) != m["map"]["fingerprint"]:
                    raise InputError("anchors were baked from a different version of this map", lib.mpath,
                                     hint="re-run `gsmap bake-anchors MAP --overwrite`")
        lib._index(lib.default_descriptor)
        return lib

    def _path(self, entry: dict) -> Path:
        """Resolved path of a manifest file entry, sha256-checked the first time."""
        rel = entry["path"]
        p = safe_child(self.root, rel, manifest=self.mpath, must_exist=False)
        if rel in self._verified:
            return p
        if not p.is_file():
            raise InputError(f"{rel} named in anchors.json is missing", self.mpath,
                             hint="re-run `gsmap bake-anchors MAP` to complete the library")
        if sha256_file(p) != entry["sha256"]:
            raise InputError(f"sha256 does not match anchors.json (file changed or corrupted)", p,
                             hint="re-run `gsmap bake-anchors MAP --overwrite`")
        with self._vlock:
            self._verified.add(rel)
        return p

    def verify_all(self) -> int:
        """Check every file's sha256 now (e.g. `gsmap info --verify`); returns the number of files."""
        n = 0
        for a in self.manifest["anchors"]:
            for kind in ("rgb", "depth", "alpha"):
                self._path(a["files"][kind])
                n += 1
        for f in self.manifest["features"].values():
            self._path(f)
            n += 1
        for ix in self.manifest["index"].values():
            for f in ix["files"].values():
                self._path(f)
                n += 1
        return n

    # -- per-anchor data -------------------------------------------------------
    def __len__(self) -> int:
        return len(self.anchors)

    def index_of(self, name: str) -> int:
        if name not in self._by_name:
            raise InputError(f"no anchor named {name!r} in the library", self.mpath)
        return self._by_name[name]

    def _files(self, name: str) -> dict:
        return self.manifest["anchors"][self.index_of(name)]["files"]

    def rgb(self, name: str) -> np.ndarray:
        """[H,W,3] float32 in [0,1]."""
        from gsmap.io.images import read_rgb

        return read_rgb(self._path(self._files(name)["rgb"]))

    def alpha(self, name: str) -> np.ndarray:
        """[H,W] float32 in [0,1]."""
        import cv2

        p = self._path(self._files(name)["alpha"])
        a = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if a is None:
            raise InputError("not a readable alpha PNG", p)
        return a.astype(np.float32) / 255.0

    def _read_depth(self, name: str) -> np.ndarray:
        from gsmap.io.exr import read_depth_exr

        a = self.anchors[self.index_of(name)]
        p = self._path(self._files(name)["depth"])
        d = read_depth_exr(p)
        if d.shape != (a.height, a.width):
            raise InputError(f"depth is {d.shape[1]}x{d.shape[0]}, anchors.json says {a.width}x{a.height}", p)
        d.setflags(write=False)
        return d

    def depth(self, name: str) -> np.ndarray:
        """[H,W] float32 z-depth in metres, +inf where the map is empty (read-only, cached)."""
        return self._depth_cache(name)

    @property
    def extractors(self) -> list[str]:
        return sorted(self.manifest["features"])

    def _read_features(self, extractor: str, name: str):
        from gsmap.anchors.features_io import read_features

        if extractor not in self.manifest["features"]:
            raise InputError(f"the anchor library has no {extractor!r} features (it has: {', '.join(self.extractors)})",
                             self.mpath, hint=f"run `gsmap bake-anchors MAP --features {extractor}+...` to add them")
        p = self._path(self.manifest["features"][extractor])
        self.index_of(name)
        return read_features(p, name)

    def features(self, extractor: str, name: str):
        """gsmap.features.Features of one anchor (cached)."""
        return self._features_cache(extractor, name)

    # -- global retrieval ------------------------------------------------------
    def _index(self, descriptor: str) -> dict[str, Any]:
        if descriptor in self._indexes:
            return self._indexes[descriptor]
        from safetensors.numpy import load_file

        from gsmap.anchors import index as ix
        from gsmap.anchors.vlad import VladCodebook

        if descriptor not in self.manifest["index"]:
            raise InputError(f"the anchor library has no {descriptor!r} index (it has: {', '.join(sorted(self.manifest['index']))})",
                             self.mpath)
        meta = self.manifest["index"][descriptor]
        vp = self._path(meta["files"]["vectors"])
        try:
            t = load_file(str(vp))
        except Exception as e:
            raise InputError(f"not a readable safetensors file ({str(e).splitlines()[0][:120]})", vp) from None
        vec = t.get("descriptors")
        if vec is None or vec.ndim != 2 or vec.shape != (len(self.anchors), meta["dim"]) or vec.dtype != np.float32:
            got = None if vec is None else f"{vec.dtype} {list(vec.shape)}"
            raise InputError(f"descriptors are {got}, expected float32 [{len(self.anchors)}, {meta['dim']}]", vp)
        fp = self._path(meta["files"]["faiss"])
        try:
            faiss_index = ix.read_index(fp)
        except Exception as e:
            raise InputError(f"not a readable faiss index ({str(e).splitlines()[0][:120]})", fp) from None
        if faiss_index.ntotal != len(self.anchors) or faiss_index.d != meta["dim"]:
            raise InputError(f"faiss index holds {faiss_index.ntotal} x {faiss_index.d}, expected "
                             f"{len(self.anchors)} x {meta['dim']}", fp)
        if "centroids" not in t:
            raise InputError("VLAD index file has no 'centroids' tensor", vp)
        try:
            codebook = VladCodebook.from_tensors(t)
        except Exception as e:
            raise InputError(f"malformed VLAD codebook ({e})", vp) from None
        if codebook.dim != meta["dim"]:
            raise InputError(f"codebook gives {codebook.dim}-d descriptors, the index holds {meta['dim']}-d", vp)
        entry = {"meta": meta, "vectors": vec, "faiss": faiss_index, "codebook": codebook}
        self._indexes[descriptor] = entry
        return entry

    def _key(self, descriptor: str | None, extractor: str | None) -> str:
        if descriptor:
            return descriptor
        if extractor:
            return f"vlad-{extractor}"
        return self.default_descriptor

    def global_descriptor(self, features, extractor: str | None = None, *, descriptor: str | None = None) -> np.ndarray:
        """The query's global descriptor [D], by the anchors' recipe (VLAD with the stored codebook).

        features: gsmap.features.Features of the query; extractor: its extractor name
        ("sift"), which picks that extractor's index (default: the library's default).
        """
        from gsmap.anchors.vlad import vlad

        e = self._index(self._key(descriptor, extractor))
        meta = e["meta"]
        d = np.asarray(features.descriptors)
        want = e["codebook"].centroids.shape[1]
        got = d.shape[1] * (8 if d.dtype == np.uint8 else 1) if d.ndim == 2 and len(d) else want
        if got != want:
            raise InputError(f"query descriptors are {got}-d but the {meta['extractor']!r} VLAD codebook is {want}-d",
                             self.mpath, hint=f"retrieve with the {meta['extractor']!r} extractor")
        return vlad(d, e["codebook"])

    @property
    def optical_axes(self) -> np.ndarray:
        """[N,3] unit viewing directions of the anchors in the world frame."""
        if self._axes is None:
            self._axes = np.array([a.T_world_cam[:3, 2] for a in self.anchors]).reshape(-1, 3)
        return self._axes

    def retrieve(self, global_desc: np.ndarray, k: int, prior_xyz=None, radius: float | None = None,
                 extractor: str | None = None, *, descriptor: str | None = None, query_features=None,
                 K: np.ndarray | None = None, rerank=None) -> list[tuple[int, float]]:
        """Top-k anchors [(index into .anchors, cosine score)], best first; with
        `prior_xyz` and `radius`, only anchors whose centre lies within radius metres
        (exact search over those).

        With the query's local features (`query_features`, gsmap.features.Features of
        the same extractor), a VLAD shortlist of `rerank.shortlist` is re-ranked by
        geometric verification (gsmap.anchors.rerank): then the order is by viewpoint
        distance to a coarse pooled-PnP pose, or by match count, not by the cosine
        score returned. K: the query's intrinsics (default: the anchors' camera scaled
        to the query image size). rerank: a RerankConfig (default RerankConfig()).
        """
        e = self._index(self._key(descriptor, extractor))
        q = np.asarray(global_desc, np.float32).reshape(-1)
        if q.shape[0] != e["meta"]["dim"]:
            raise ValueError(f"query descriptor has {q.shape[0]} dims, the index {e['meta']['dim']}")
        if prior_xyz is not None and (radius is None or not radius > 0):
            raise InputError(f"a prior position needs a radius > 0 metres, got {radius}")
        if query_features is None:
            return self._global_top(e, q, k, prior_xyz, radius)
        from gsmap.anchors.rerank import RerankConfig, rerank as rerank_shortlist

        cfg = rerank or RerankConfig()
        shortlist = self._global_top(e, q, max(k, cfg.shortlist), prior_xyz, radius)
        allowed = None
        if prior_xyz is not None:
            p = np.asarray(prior_xyz, np.float64).reshape(3)
            allowed = lambda ids: np.linalg.norm(self.positions.centres[ids] - p, axis=1) <= radius  # noqa: E731
        if K is None:
            from gsmap.geometry import scale_intrinsics

            a = self.anchors[0]
            w, h = query_features.image_size
            K = scale_intrinsics(a.K, w / a.width, h / a.height)
        r = rerank_shortlist(self, query_features, shortlist, k, extractor=e["meta"]["extractor"],
                             K_q=np.asarray(K, np.float64), allowed=allowed, cfg=cfg)
        return [(i, float(e["vectors"][i] @ q)) for i in r.ids]

    def _global_top(self, e: dict, q: np.ndarray, k: int, prior_xyz, radius) -> list[tuple[int, float]]:
        from gsmap.anchors import index as ix

        if prior_xyz is not None:
            ids, s = ix.search_subset(e["vectors"], self.positions.within(prior_xyz, radius), q, k)
        else:
            ids, s = ix.search(e["faiss"], q, k)
        return [(int(i), float(v)) for i, v in zip(ids, s)]
