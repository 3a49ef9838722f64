"""Multi-view geometry with known poses, batched over many points in numpy.

Observations are flat arrays: obs_point [M] (which point), obs_image [M]
(which camera), obs_uv [M,2] (gsmap pixels, centres at integers). Cameras are
given as T_cam_world [C,4,4] and one K [3,3] (one camera for the drive).
"""
from __future__ import annotations

import numpy as np



def tracks_by_length(obs_point: np.ndarray):
    """Observations [M] (point id of each) grouped into tracks of equal length L >= 2,
    so a per-track computation runs batched: yields (point ids [T], observation
    indices [T,L]) per length."""
    order = np.argsort(obs_point, kind="stable")
    pts, starts, counts = np.unique(obs_point[order], return_index=True, return_counts=True)
    for L in np.unique(counts):
        if L < 2:
            continue
        sel = counts == L
        yield pts[sel], order[starts[sel][:, None] + np.arange(L)[None, :]]


def fundamental_from_poses(K: np.ndarray, T_cam0_world: np.ndarray, T_cam1_world: np.ndarray) -> np.ndarray:
    """F [3,3] with x1^T F x0 = 0 for pixels x0 in camera 0 and x1 in camera 1."""
    T10 = T_cam1_world @ np.linalg.inv(T_cam0_world)
    R, t = T10[:3, :3], T10[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Kinv = np.linalg.inv(K)
    return Kinv.T @ tx @ R @ Kinv


def sampson_distance(F: np.ndarray, uv0: np.ndarray, uv1: np.ndarray) -> np.ndarray:
    """First-order geometric distance [M] (pixels) of matches uv0 [M,2] <-> uv1 [M,2] to F."""
    x0 = np.hstack([uv0, np.ones((len(uv0), 1))])
    x1 = np.hstack([uv1, np.ones((len(uv1), 1))])
    Fx0 = x0 @ F.T
    Ftx1 = x1 @ F
    num = np.einsum("ij,ij->i", x1, Fx0)
    den = Fx0[:, 0] ** 2 + Fx0[:, 1] ** 2 + Ftx1[:, 0] ** 2 + Ftx1[:, 1] ** 2
    return np.abs(num) / np.sqrt(np.maximum(den, 1e-300))


def triangulate_dlt(obs_point: np.ndarray, obs_image: np.ndarray, obs_uv: np.ndarray, n_points: int,
                    K: np.ndarray, T_cam_world: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation of every point from its observations -> X [n_points,3]
    (NaN where a point has fewer than 2 observations or is at infinity).

    Works in normalised camera coordinates (K^-1 applied) for conditioning, and
    batches points of equal track length into one SVD call.
    """
    X = np.full((n_points, 3), np.nan)
    if len(obs_point) == 0:
        return X
    xn = (obs_uv - K[:2, 2]) / np.array([K[0, 0], K[1, 1]])
    P = T_cam_world[obs_image, :3, :]                                   # [M,3,4]
    rows = np.concatenate([xn[:, :1, None] * P[:, 2:3] - P[:, 0:1],     # u p3 - p1
                           xn[:, 1:2, None] * P[:, 2:3] - P[:, 1:2]], axis=1)  # [M,2,4]
    for pts, obs in tracks_by_length(obs_point):
        A = rows[obs].reshape(len(pts), -1, 4)                           # [T,2L,4]
        # normalise rows so every observation weighs the same
        A = A / np.maximum(np.linalg.norm(A, axis=2, keepdims=True), 1e-12)
        _, _, Vt = np.linalg.svd(A)
        h = Vt[:, -1, :]
        w = h[:, 3]
        ok = np.abs(w) > 1e-12
        out = np.full((len(h), 3), np.nan)
        out[ok] = h[ok, :3] / w[ok, None]
        X[pts] = out
    return X


def project(X: np.ndarray, obs_point: np.ndarray, obs_image: np.ndarray, K: np.ndarray,
            T_cam_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(uv [M,2] projections of each observation's point, z [M] depth in that camera)."""
    T = T_cam_world[obs_image]
    Xc = np.einsum("mij,mj->mi", T[:, :3, :3], X[obs_point]) + T[:, :3, 3]
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = Xc[:, :2] / z[:, None] * np.array([K[0, 0], K[1, 1]]) + K[:2, 2]
    return uv, z


def reprojection_errors(X, obs_point, obs_image, obs_uv, K, T_cam_world) -> tuple[np.ndarray, np.ndarray]:
    """(pixel error [M] of each observation, inf where non-finite or behind; depth z [M])."""
    uv, z = project(X, obs_point, obs_image, K, T_cam_world)
    err = np.linalg.norm(uv - obs_uv, axis=1)
    err[~np.isfinite(err) | ~(z > 0)] = np.inf
    return err, z


def _normal_equations(X, obs_point, obs_image, obs_uv, K, T_cam_world):
    """Per point: H = sum J^T J [N,3,3], g = sum J^T r [N,3] of the reprojection residuals."""
    n = len(X)
    fx, fy = K[0, 0], K[1, 1]
    T = T_cam_world[obs_image]
    R = T[:, :3, :3]
    Xc = np.einsum("mij,mj->mi", R, X[obs_point]) + T[:, :3, 3]
    x, y, z = Xc[:, 0], Xc[:, 1], Xc[:, 2]
    good = z > 1e-6
    zs = np.where(good, z, 1.0)
    uv = np.stack([fx * x / zs + K[0, 2], fy * y / zs + K[1, 2]], axis=1)
    r = np.where(good[:, None], uv - obs_uv, 0.0)                       # [M,2]
    Jp = np.zeros((len(z), 2, 3))
    Jp[:, 0, 0] = fx / zs
    Jp[:, 0, 2] = -fx * x / zs ** 2
    Jp[:, 1, 1] = fy / zs
    Jp[:, 1, 2] = -fy * y / zs ** 2
    J = np.einsum("mab,mbc->mac", Jp, R) * good[:, None, None]          # [M,2,3]
    H = np.zeros((n, 3, 3))
    g = np.zeros((n, 3))
    np.add.at(H, obs_point, np.einsum("mab,mac->mbc", J, J))
    np.add.at(g, obs_point, np.einsum("mab,ma->mb", J, r))
    return H, g


def position_std(X, obs_point, obs_image, obs_uv, K, T_cam_world, sigma_px: float = 1.0) -> np.ndarray:
    """Largest 1-sigma axis (m) [N] of each point's position error for `sigma_px` pixel
    noise (Gauss-Newton covariance sigma^2 H^-1, poses fixed); inf when unconstrained."""
    H, _ = _normal_equations(X, obs_point, obs_image, obs_uv, K, T_cam_world)
    out = np.full(len(X), np.inf)
    ok = np.isfinite(X).all(1) & np.isfinite(H).all((1, 2))
    ev = np.zeros((len(X), 3))
    ev[ok] = np.linalg.eigvalsh(H[ok])
    ok &= ev[:, 0] > 1e-12
    out[ok] = sigma_px / np.sqrt(ev[ok, 0])
    return out


def refine_points(X: np.ndarray, obs_point: np.ndarray, obs_image: np.ndarray, obs_uv: np.ndarray,
                  K: np.ndarray, T_cam_world: np.ndarray, iters: int = 5, damping: float = 1e-6) -> np.ndarray:
    """Gauss-Newton (lightly damped) on the reprojection error of each point, poses fixed.

    Each point has a 3x3 normal system, accumulated over its observations with
    np.add.at and solved in one batched call. Steps that raise a point's error
    are rejected for that point.
    """
    X = X.copy()
    n = len(X)

    def cost(Xc):
        uv, z = project(Xc, obs_point, obs_image, K, T_cam_world)
        r2 = np.sum((uv - obs_uv) ** 2, axis=1)
        r2[~np.isfinite(r2) | ~(z > 0)] = 1e12
        c = np.zeros(n)
        np.add.at(c, obs_point, r2)
        return c

    c0 = cost(X)
    for _ in range(iters):
        H, g = _normal_equations(X, obs_point, obs_image, obs_uv, K, T_cam_world)
        H += damping * np.eye(3) * np.maximum(np.trace(H, axis1=1, axis2=2), 1e-12)[:, None, None] / 3
        ok = np.isfinite(X).all(1) & (np.linalg.det(H) > 1e-30)
        step = np.zeros_like(X)
        step[ok] = np.linalg.solve(H[ok], -g[ok][:, :, None])[:, :, 0]
        Xn = X + step
        c1 = cost(Xn)
        better = ok & (c1 < c0)
        X[better] = Xn[better]
        c0 = np.where(better, c1, c0)
        if not better.any():
            break
    return X


def max_ray_angle(X: np.ndarray, obs_point: np.ndarray, obs_image: np.ndarray,
                  T_cam_world: np.ndarray) -> np.ndarray:
    """Largest angle (radians) [N] between any two viewing rays of each point (0 for < 2 rays)."""
    n = len(X)
    C = np.linalg.inv(T_cam_world)[:, :3, 3]                             # camera centres [C,3]
    rays = X[obs_point] - C[obs_image]
    rays /= np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-12)
    out = np.zeros(n)
    for pts, obs in tracks_by_length(obs_point):
        r = rays[obs]                                                    # [T,L,3]
        cos = np.einsum("tid,tjd->tij", r, r)
        out[pts] = np.arccos(np.clip(cos.min(axis=(1, 2)), -1.0, 1.0))
    return out
