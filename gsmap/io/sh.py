"""Real spherical harmonics as 3DGS uses them (degree <= 3), and their rotation.

Colour of a Gaussian seen along unit direction d: rgb = 0.5 + sum_k sh[k] * Y_k(d),
sh[:, 0] the DC term (Y_0 = C0). When a node's Gaussians move from their own
frame into the world by a rotation R, their view-dependent colour must follow:
`rotate_sh` turns box-frame coefficients into world-frame ones.
"""
from __future__ import annotations

import functools

import numpy as np
import torch

C0 = 0.28209479177387814
_C1 = 0.4886025119029199
_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
       -0.4570457994644658, 1.445305721320277, -0.5900435899266435)


def sh_degree_of(K: int) -> int:
    """Number of coefficients K = (deg+1)^2 -> deg; ValueError if K is not 1, 4, 9 or 16."""
    deg = int(round(np.sqrt(K))) - 1
    if (deg + 1) ** 2 != K or not 0 <= deg <= 3:
        raise ValueError(f"SH coefficient count {K} is not (deg+1)^2 for a degree 0..3")
    return deg


def sh_basis(dirs: np.ndarray, deg: int) -> np.ndarray:
    """dirs [M,3] unit vectors -> Y [M,(deg+1)^2] in 3DGS's order and signs (float64)."""
    d = np.asarray(dirs, dtype=np.float64)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    out = [np.full_like(x, C0)]
    if deg >= 1:
        out += [-_C1 * y, _C1 * z, -_C1 * x]
    if deg >= 2:
        xx, yy, zz = x * x, y * y, z * z
        out += [_C2[0] * x * y, _C2[1] * y * z, _C2[2] * (2 * zz - xx - yy), _C2[3] * x * z, _C2[4] * (xx - yy)]
    if deg >= 3:
        out += [_C3[0] * y * (3 * xx - yy), _C3[1] * x * y * z, _C3[2] * y * (4 * zz - xx - yy),
                _C3[3] * z * (2 * zz - 3 * xx - 3 * yy), _C3[4] * x * (4 * zz - xx - yy),
                _C3[5] * z * (xx - yy), _C3[6] * x * (xx - 3 * yy)]
    return np.stack(out, axis=1)


def sh_to_rgb(sh: torch.Tensor, dirs: torch.Tensor | None = None) -> torch.Tensor:
    """sh [N,K,3], dirs [N,3] unit (None: DC only) -> rgb [N,3] clamped to [0,1]."""
    if dirs is None:
        return (0.5 + C0 * sh[:, 0]).clamp(0, 1)
    deg = sh_degree_of(sh.shape[1])
    Y = torch.from_numpy(sh_basis(dirs.detach().cpu().numpy(), deg)).to(sh)
    return (0.5 + torch.einsum("nk,nkc->nc", Y, sh)).clamp(0, 1)


@functools.lru_cache(maxsize=4)
def _sample_dirs(n: int = 64) -> np.ndarray:
    rng = np.random.default_rng(0)
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def sh_rotation_matrix(R: np.ndarray, deg: int) -> np.ndarray:
    """Block-diagonal M [(deg+1)^2]^2 with sum_k (M sh)_k Y_k(R d) == sum_k sh_k Y_k(d).

    Each band l is closed under rotation, so per band Y_l(R^T d) = D_l Y_l(d);
    D_l is fitted exactly (up to float64 rounding) from 64 directions.
    """
    R = np.asarray(R, dtype=np.float64)
    K = (deg + 1) ** 2
    M = np.zeros((K, K))
    M[0, 0] = 1.0
    d = _sample_dirs()
    A = sh_basis(d, deg)
    B = sh_basis(d @ R, deg)  # rows: Y(R^T d_i)
    for l in range(1, deg + 1):
        s = slice(l * l, (l + 1) * (l + 1))
        X, *_ = np.linalg.lstsq(A[:, s], B[:, s], rcond=None)  # A X = B, X = D_l^T
        M[s, s] = X
    return M


def rotate_sh(sh: torch.Tensor, R: np.ndarray) -> torch.Tensor:
    """sh [N,K,3] in a node's frame -> [N,K,3] in the frame that R [3,3] rotates it into."""
    K = sh.shape[1]
    if K == 1:
        return sh.clone()
    M = torch.from_numpy(sh_rotation_matrix(R, sh_degree_of(K))).to(sh.dtype)
    return torch.einsum("jk,nkc->njc", M, sh)
