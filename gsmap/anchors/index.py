"""Nearest-anchor search: a faiss index over unit global descriptors (inner
product = cosine), and a KD-tree over anchor centres for prior-restricted
retrieval.

Small libraries use the exhaustive `IndexFlatIP` (exact; ~2 ms at 10k x 256-d
on one core); larger ones an inverted file (`IndexIVFFlat`, inner product,
nlist ~ 4 sqrt(N) cells, `IVF_NPROBE` of them searched), whose search cost grows
with sqrt(N) and which builds in about a minute at 1M. An HNSW graph
(`IndexHNSWFlat`, log N search) is available on request; it searches fast but
takes ~20 min per million anchors to build on one core. Indexes are stored with `faiss.write_index` (faiss's own
binary format, no pickle); the KD-tree is rebuilt from the centres at load.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gsmap.io.atomic import atomic_path

HNSW_M = 32               # graph degree: recall vs memory
HNSW_EF_CONSTRUCTION = 80
HNSW_EF_SEARCH = 96       # search beam: measured recall@1 >= 0.99 vs exact on bench data
AUTO_FLAT_MAX = 10_000    # up to here exact search is under ~2 ms on one core (256-d)
IVF_NPROBE = 32           # cells searched per query
IVF_TRAIN_PER_CELL = 32   # k-means training sample per cell


def index_kind_for(n: int, kind: str = "auto") -> str:
    if kind not in ("auto", "flat", "ivf", "hnsw"):
        raise ValueError(f"unknown index kind {kind!r} (auto, flat, ivf, hnsw)")
    if kind != "auto":
        return kind
    return "flat" if n <= AUTO_FLAT_MAX else "ivf"


def ivf_nlist(n: int) -> int:
    return int(np.clip(round(4 * np.sqrt(max(n, 1))), 1, 65536))


def build_index(vectors: np.ndarray, kind: str = "auto"):
    """faiss index over unit vectors [N,D] float32 (inner product)."""
    import faiss

    X = np.ascontiguousarray(vectors, dtype=np.float32)
    n, d = X.shape
    k = index_kind_for(n, kind)
    if k == "flat":
        index = faiss.IndexFlatIP(d)
    elif k == "ivf":
        nlist = min(ivf_nlist(n), max(1, n // 8))
        index = faiss.IndexIVFFlat(faiss.IndexFlatIP(d), d, nlist, faiss.METRIC_INNER_PRODUCT)
        index.cp.seed = 0
        m = min(n, nlist * IVF_TRAIN_PER_CELL)
        sample = X if m == n else X[np.random.default_rng(0).choice(n, m, replace=False)]
        index.train(sample)
        index.nprobe = min(IVF_NPROBE, nlist)
    else:
        index = faiss.IndexHNSWFlat(d, HNSW_M, faiss.METRIC_INNER_PRODUCT)
        index.hnsw.efConstruction = HNSW_EF_CONSTRUCTION
        index.hnsw.efSearch = HNSW_EF_SEARCH
    index.add(X)
    return index


def index_kind(index) -> str:
    import faiss

    if isinstance(index, faiss.IndexHNSW):
        return "hnsw"
    if isinstance(index, faiss.IndexIVF):
        return "ivf"
    return "flat"


def write_index(index, path: str | Path) -> Path:
    import faiss

    with atomic_path(path) as tmp:
        faiss.write_index(index, str(tmp))
    return Path(path)


def read_index(path: str | Path):
    import faiss

    index = faiss.read_index(str(path))
    if isinstance(index, faiss.IndexHNSW):
        index.hnsw.efSearch = max(index.hnsw.efSearch, HNSW_EF_SEARCH)
    elif isinstance(index, faiss.IndexIVF):
        index.nprobe = max(index.nprobe, min(IVF_NPROBE, index.nlist))
    return index


def search(index, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Top-k of one query [D] -> (ids [<=k] int64, scores [<=k] float32), best first."""
    k = int(min(k, index.ntotal))
    if k <= 0:
        return np.zeros(0, np.int64), np.zeros(0, np.float32)
    D, I = index.search(np.ascontiguousarray(q, np.float32).reshape(1, -1), k)
    ok = I[0] >= 0
    return I[0][ok].astype(np.int64), D[0][ok].astype(np.float32)


def search_subset(vectors: np.ndarray, ids: np.ndarray, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Exact top-k among the rows `ids` of `vectors` [N,D] (prior-restricted retrieval)."""
    ids = np.asarray(ids, np.int64)
    if len(ids) == 0 or k <= 0:
        return np.zeros(0, np.int64), np.zeros(0, np.float32)
    s = vectors[ids] @ np.asarray(q, np.float32).reshape(-1)
    k = min(k, len(ids))
    top = np.argpartition(-s, k - 1)[:k]
    top = top[np.lexsort((ids[top], -s[top]))]
    return ids[top], s[top].astype(np.float32)


class PositionIndex:
    """KD-tree over anchor camera centres [N,3]."""

    def __init__(self, centres: np.ndarray):
        from scipy.spatial import cKDTree

        self.centres = np.asarray(centres, np.float64).reshape(-1, 3)
        self.tree = cKDTree(self.centres) if len(self.centres) else None

    def within(self, xyz, radius: float) -> np.ndarray:
        """Sorted ids of anchors whose centre lies within `radius` metres of xyz."""
        if self.tree is None:
            return np.zeros(0, np.int64)
        return np.asarray(sorted(self.tree.query_ball_point(np.asarray(xyz, np.float64).reshape(3), float(radius))), np.int64)

    def nearest(self, xyz, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """(distances [k], ids [k]) of the k nearest anchor centres."""
        k = min(k, len(self.centres))
        d, i = self.tree.query(np.asarray(xyz, np.float64).reshape(3), k=k)
        return np.atleast_1d(d), np.atleast_1d(i).astype(np.int64)
