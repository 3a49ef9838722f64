"""Lift 2D keypoints to 3D with a depth map (anchor render or projected LiDAR).

An exact-pixel lookup lifts few matches: projected LiDAR is sparse, and
keypoints sit on edges where rendered depth jumps. So each keypoint looks at a
small window, takes the nearest surface in it (the cluster of depths within
`max_rel_spread` of the smallest), and

- interpolates bilinearly at the sub-pixel position when its four neighbours
  are all valid and within `max_rel_spread` of each other (dense, locally
  consistent depth, including slanted surfaces such as the road);
- otherwise uses the inverse-distance-weighted mean of the surface's samples;
- rejects it when the window has no valid depth, or when the sample closest to
  the keypoint lies behind the nearest surface (the keypoint is on the far side
  of a depth edge, where the surface it belongs to is ambiguous).

Depth is z-depth in metres; 0, negative, NaN and inf are invalid.
"""
from __future__ import annotations

import numpy as np

from gsmap.errors import InputError


def lookup_depth(
    keypoints: np.ndarray,        # [M,2] pixel (u,v), centres at integers
    depth: np.ndarray,            # [H,W] z-depth
    *,
    window_px: int = 3,
    max_rel_spread: float = 0.05,
    min_samples: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Depth at each keypoint -> (z [M] float64, valid [M] bool); invalid z is NaN."""
    kp = np.asarray(keypoints, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(depth)
    if d.ndim != 2:
        raise InputError(f"depth must be [H,W], got shape {d.shape}")
    H, W = d.shape
    m = len(kp)
    z_out = np.full(m, np.nan)
    if m == 0:
        return z_out, np.zeros(0, bool)
    d = d.astype(np.float64, copy=False)
    good = np.isfinite(d) & (d > 0)
    dd = np.where(good, d, np.inf)

    r = int(window_px)
    off = np.arange(-r, r + 1)
    ou, ov = np.meshgrid(off, off, indexing="xy")
    ou, ov = ou.ravel(), ov.ravel()                        # [S]
    finite_kp = np.isfinite(kp).all(axis=1)
    kp = np.where(finite_kp[:, None], kp, -1e6)           # far outside: no samples
    ui = np.rint(kp[:, 0]).astype(np.int64)
    vi = np.rint(kp[:, 1]).astype(np.int64)
    U = ui[:, None] + ou[None]                             # [M,S]
    V = vi[:, None] + ov[None]
    inside = (U >= 0) & (U < W) & (V >= 0) & (V < H)
    samples = np.full(U.shape, np.inf)
    samples[inside] = dd[V[inside], U[inside]]
    valid_s = np.isfinite(samples)

    dmin = samples.min(axis=1)                             # nearest surface
    has = np.isfinite(dmin)
    limit = dmin * (1.0 + max_rel_spread)
    near = valid_s & (samples <= limit[:, None])
    # image distance of each sample to the sub-pixel keypoint
    dist2 = (U - kp[:, :1]) ** 2 + (V - kp[:, 1:2]) ** 2
    dist2_valid = np.where(valid_s, dist2, np.inf)
    closest = np.argmin(dist2_valid, axis=1)
    closest_is_near = near[np.arange(m), closest]
    ok = has & closest_is_near & (near.sum(axis=1) >= min_samples) & finite_kp

    # inverse-distance-weighted mean over the nearest surface
    w = np.where(near, 1.0 / (dist2 + 0.25), 0.0)
    z_idw = (w * np.where(near, samples, 0.0)).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-300)

    # bilinear where the 4 neighbours exist and lie on the nearest surface
    u0 = np.floor(kp[:, 0]).astype(np.int64)
    v0 = np.floor(kp[:, 1]).astype(np.int64)
    inb = finite_kp & (u0 >= 0) & (v0 >= 0) & (u0 + 1 < W) & (v0 + 1 < H)
    z_bil = np.full(m, np.nan)
    if inb.any():
        a = kp[inb, 0] - u0[inb]
        b = kp[inb, 1] - v0[inb]
        uu, vv = u0[inb], v0[inb]
        q = np.stack([dd[vv, uu], dd[vv, uu + 1], dd[vv + 1, uu], dd[vv + 1, uu + 1]], axis=1)
        # Locally consistent (all four valid, within max_rel_spread of each other):
        # judged on the 2x2 cell itself, not against the window's nearest depth, so
        # slanted surfaces (the road, walls seen at a grazing angle) still lift.
        # A nearer surface one pixel away means the cell is on the far side of a
        # depth edge: ambiguous, left to the window rule below (which rejects it).
        ring = np.stack([dd[np.clip(vv + dv, 0, H - 1), np.clip(uu + du, 0, W - 1)]
                         for dv in (-1, 0, 1, 2) for du in (-1, 0, 1, 2)], axis=1).min(axis=1)
        with np.errstate(invalid="ignore"):
            qmin = q.min(axis=1)
            consistent = (np.all(np.isfinite(q), axis=1) & (q.max(axis=1) <= qmin * (1.0 + max_rel_spread))
                          & (ring * (1.0 + max_rel_spread) >= qmin))
        with np.errstate(invalid="ignore"):
            zb = (1 - a) * (1 - b) * q[:, 0] + a * (1 - b) * q[:, 1] + (1 - a) * b * q[:, 2] + a * b * q[:, 3]
        z_bil[np.flatnonzero(inb)[consistent]] = zb[consistent]
    use_bil = np.isfinite(z_bil)
    z = np.where(use_bil, z_bil, z_idw)
    ok = (ok | use_bil) & finite_kp
    z_out[ok] = z[ok]
    return z_out, ok


def lift_keypoints(
    keypoints: np.ndarray,        # [M,2] pixel (u,v), centres at integers
    depth: np.ndarray,            # [H,W] z-depth (inf/0/nan = invalid)
    K: np.ndarray,                # [3,3]
    T_world_cam: np.ndarray,      # [4,4] camera -> world
    *,
    window_px: int = 3,
    max_rel_spread: float = 0.05,
    min_samples: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints -> (points3d [M,3] in world (NaN where invalid), valid [M] bool)."""
    K = np.asarray(K, dtype=np.float64)
    T = np.asarray(T_world_cam, dtype=np.float64)
    if K.shape != (3, 3) or T.shape != (4, 4):
        raise InputError(f"K must be [3,3] and T_world_cam [4,4], got {K.shape} and {T.shape}")
    kp = np.asarray(keypoints, dtype=np.float64).reshape(-1, 2)
    z, valid = lookup_depth(kp, depth, window_px=window_px, max_rel_spread=max_rel_spread, min_samples=min_samples)
    x = (kp[:, 0] - K[0, 2] - K[0, 1] * (kp[:, 1] - K[1, 2]) / K[1, 1]) / K[0, 0]
    y = (kp[:, 1] - K[1, 2]) / K[1, 1]
    pc = np.stack([x * z, y * z, z], axis=1)
    pw = pc @ T[:3, :3].T + T[:3, 3]
    pw[~valid] = np.nan
    return pw, valid
