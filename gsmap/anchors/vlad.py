"""Global image descriptors that need no weights from a hub.

VLAD (Jégou et al. 2010, with the fixes of Arandjelović & Zisserman 2013 "All
about VLAD"): local descriptors [N,D] are assigned to the nearest of K k-means
centroids fitted on the anchors; the residuals are summed per centroid,
intra-normalised (each centroid's block to unit L2, so bursts of similar
features, e.g. a repeated facade, cannot dominate), power-normalised (signed
square root) and L2-normalised. Optional PCA-whitening (Jégou & Chum 2012)
projects to fewer dimensions with equalised variances and L2-normalises again.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class VladCodebook:
    """Centroids [K,D] float32, plus an optional PCA-whitening (mean [K*D], proj [P,K*D])."""

    centroids: np.ndarray
    pca_mean: np.ndarray | None = None
    pca_proj: np.ndarray | None = None

    @property
    def raw_dim(self) -> int:
        return int(self.centroids.shape[0] * self.centroids.shape[1])

    @property
    def dim(self) -> int:
        return int(self.pca_proj.shape[0]) if self.pca_proj is not None else self.raw_dim

    def tensors(self) -> dict[str, np.ndarray]:
        t = {"centroids": np.ascontiguousarray(self.centroids, np.float32)}
        if self.pca_proj is not None:
            t["pca_mean"] = np.ascontiguousarray(self.pca_mean, np.float32)
            t["pca_proj"] = np.ascontiguousarray(self.pca_proj, np.float32)
        return t

    @classmethod
    def from_tensors(cls, t: dict[str, np.ndarray]) -> "VladCodebook":
        return cls(np.asarray(t["centroids"], np.float32), t.get("pca_mean"), t.get("pca_proj"))


def _as_float(desc: np.ndarray) -> np.ndarray:
    d = np.asarray(desc)
    if d.dtype == np.uint8:  # binary descriptors (ORB): unpack bits to {0,1} floats
        d = np.unpackbits(d, axis=1)
    return np.ascontiguousarray(d, dtype=np.float32)


def fit_codebook(descriptor_sets: list[np.ndarray], k: int = 64, *, max_train: int = 200_000,
                 niter: int = 20, seed: int = 0) -> VladCodebook:
    """k-means centroids over the pooled local descriptors of the anchors (faiss).

    At most `max_train` descriptors (a seeded random sample) train the codebook;
    k shrinks when there are fewer than 4k descriptors in all.
    """
    import faiss

    sets = [_as_float(d) for d in descriptor_sets if len(d)]
    if not sets:
        raise ValueError("no local descriptors to fit a VLAD codebook on")
    X = np.concatenate(sets, axis=0)
    rng = np.random.default_rng(seed)
    if len(X) > max_train:
        X = X[rng.choice(len(X), max_train, replace=False)]
    k = int(max(1, min(k, len(X) // 4)))
    km = faiss.Kmeans(X.shape[1], k, niter=niter, seed=seed, verbose=False, max_points_per_centroid=max(256, len(X) // k + 1))
    km.train(X)
    return VladCodebook(np.ascontiguousarray(km.centroids, dtype=np.float32))


def vlad_raw(descriptors: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    """Intra-, power- and L2-normalised VLAD [K*D] of local descriptors [N,D]; zeros if N == 0."""
    C = np.asarray(centroids, np.float32)
    Kc, D = C.shape
    X = _as_float(descriptors)
    if len(X) == 0:
        return np.zeros(Kc * D, np.float32)
    if X.shape[1] != D:
        raise ValueError(f"descriptors have dimension {X.shape[1]}, the codebook {D}")
    # nearest centroid by squared distance (|x|^2 is constant per row)
    assign = np.argmin((C * C).sum(1)[None, :] - 2.0 * X @ C.T, axis=1)
    V = np.zeros((Kc, D), np.float64)
    np.add.at(V, assign, X.astype(np.float64))
    counts = np.bincount(assign, minlength=Kc).astype(np.float64)
    V -= counts[:, None] * C
    n = np.linalg.norm(V, axis=1, keepdims=True)
    V = np.where(n > 0, V / np.maximum(n, 1e-12), 0.0)
    v = V.reshape(-1)
    v = np.sign(v) * np.sqrt(np.abs(v))
    nv = np.linalg.norm(v)
    return (v / nv if nv > 0 else v).astype(np.float32)


def fit_pca_whitening(vlads: np.ndarray, dim: int, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """PCA-whitening fitted on the anchor VLADs [M,K*D] -> (mean [K*D], proj [P,K*D]), P <= min(dim, M-1).

    Eigenvalues are floored at a fraction of the largest so near-empty
    directions of a small library are not blown up into noise.
    """
    X = np.asarray(vlads, np.float64)
    mean = X.mean(0)
    Xc = X - mean
    # thin SVD: rows of Vt are principal directions, s^2/(M-1) the variances
    _, s, Vt = np.linalg.svd(Xc, full_matrices=False)
    p = int(max(1, min(dim, len(X) - 1, int((s > 1e-8 * max(s[0], 1e-30)).sum()))))
    var = s[:p] ** 2 / max(len(X) - 1, 1)
    var = np.maximum(var, var[0] * 1e-2 + eps)
    proj = Vt[:p] / np.sqrt(var)[:, None]
    return mean.astype(np.float32), proj.astype(np.float32)


def apply_pca(v: np.ndarray, mean: np.ndarray, proj: np.ndarray) -> np.ndarray:
    """[..., K*D] -> whitened and L2-normalised [..., P]."""
    y = (np.asarray(v, np.float32) - mean) @ proj.T
    n = np.linalg.norm(y, axis=-1, keepdims=True)
    return (y / np.maximum(n, 1e-12)).astype(np.float32)


def vlad(descriptors: np.ndarray, codebook: VladCodebook) -> np.ndarray:
    """The global descriptor [codebook.dim] of one image's local descriptors [N,D]."""
    v = vlad_raw(descriptors, codebook.centroids)
    if codebook.pca_proj is not None:
        if not np.any(v):
            return np.zeros(codebook.dim, np.float32)
        v = apply_pca(v, codebook.pca_mean, codebook.pca_proj)
    return v
