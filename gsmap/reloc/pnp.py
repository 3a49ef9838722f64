"""Absolute pose from 2D-3D correspondences: the one module that imports pycolmap.

LO-RANSAC (P3P) then non-linear refinement of the reprojection error, via
`pycolmap.estimate_and_refine_absolute_pose`. gsmap pixels have their centres
at integers, COLMAP's at .5: both the keypoints and the principal point are
shifted by +0.5 on the way in (shifting only one would tilt the rotation by
about 0.5 px / f, 0.04 deg on KITTI).

The result is checked before it is called a success: enough inliers, inliers
that are not (nearly) collinear in 3D or in the image, a finite covariance.
A degenerate or weak solution comes back as `success=False` with the reason,
never as a silent wrong pose.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap

from gsmap.errors import InputError

# Inlier sets whose second principal extent is below this fraction of the first
# are treated as collinear: the pose about that line is not observable.
MIN_SPREAD_RATIO = 0.02


@dataclass
class PnPResult:
    success: bool
    T_cam_world: np.ndarray | None        # [4,4] world -> camera
    inlier_mask: np.ndarray               # [M] bool
    num_inliers: int
    covariance: np.ndarray | None         # [6,6] of cam_from_world: (rotation tangent [rad], translation [m]),
                                          # assuming 1 px reprojection noise; scale by reproj_rmse_px**2
    reason: str | None
    reproj_rmse_px: float | None = None   # RMS reprojection error over the inliers

    @property
    def T_world_cam(self) -> np.ndarray | None:
        if self.T_cam_world is None:
            return None
        from gsmap.geometry import invert_T
        return invert_T(self.T_cam_world)


def _fail(m: int, reason: str, T=None, mask=None, cov=None, rmse=None) -> PnPResult:
    mask = np.zeros(m, bool) if mask is None else mask
    return PnPResult(False, T, mask, int(mask.sum()), cov, reason, rmse)


def _check_inputs(points2d, points3d, K, width, height):
    p2 = np.asarray(points2d, dtype=np.float64)
    p3 = np.asarray(points3d, dtype=np.float64)
    if p2.ndim != 2 or p2.shape[1] != 2:
        raise InputError(f"points2d must be [M,2], got shape {p2.shape}")
    if p3.ndim != 2 or p3.shape[1] != 3 or len(p3) != len(p2):
        raise InputError(f"points3d must be [M,3] with M={len(p2)}, got shape {p3.shape}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"K must be a finite [3,3] intrinsic matrix with positive focal lengths, got {K.tolist()}")
    if abs(K[0, 1]) > 1e-9 * K[0, 0]:
        raise InputError("K has skew; only pinhole cameras without skew are supported")
    if int(width) <= 0 or int(height) <= 0:
        raise InputError(f"image size must be positive, got {width}x{height}")
    return p2, p3, K


def _camera(K: np.ndarray, width: int, height: int) -> pycolmap.Camera:
    # COLMAP: pixel centres at .5 -> principal point + 0.5 (the keypoints get the same shift).
    return pycolmap.Camera(
        model="PINHOLE", width=int(width), height=int(height),
        params=[K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5],
    )


def _rigid_to_T(rigid) -> np.ndarray:
    T = np.eye(4)
    T[:3, :] = np.asarray(rigid.matrix())
    return T


def reprojection_errors(T_cam_world: np.ndarray, points2d: np.ndarray, points3d: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel distance [M] of each 3D point projected with T_cam_world to its 2D point (inf behind the camera)."""
    pc = points3d @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = pc[:, :2] / z[:, None] * np.array([K[0, 0], K[1, 1]]) + K[:2, 2]
        err = np.linalg.norm(uv - points2d, axis=1)
    err[~(z > 1e-9) | ~np.isfinite(err)] = np.inf
    return err


def _spread_ratio(x: np.ndarray) -> float:
    """Second over first singular value of centred points [n,d] (0 when collinear)."""
    if len(x) < 3:
        return 0.0
    s = np.linalg.svd(x - x.mean(axis=0), compute_uv=False)
    return float(s[1] / s[0]) if s[0] > 0 else 0.0


def estimate_pose_pnp(
    points2d: np.ndarray,          # [M,2] gsmap pixels (centres at integers)
    points3d: np.ndarray,          # [M,3] world
    K: np.ndarray,                 # [3,3]
    width: int,
    height: int,
    *,
    max_error_px: float = 3.0,
    min_inliers: int = 12,
    refine: bool = True,
    init_T_cam_world: np.ndarray | None = None,
    ransac_confidence: float = 0.9999,
    max_ransac_trials: int = 10000,
    seed: int = 0,
) -> PnPResult:
    """Camera pose T_cam_world from 2D-3D matches with outliers.

    Rows with non-finite values count as outliers. With `init_T_cam_world`
    (e.g. the previous iteration), the prior is refined on its own inliers too
    and the solution with more inliers wins, so a good prior is never lost to
    an unlucky RANSAC draw.
    """
    p2, p3, K = _check_inputs(points2d, points3d, K, width, height)
    m = len(p2)
    finite = np.all(np.isfinite(p2), axis=1) & np.all(np.isfinite(p3), axis=1)
    idx = np.flatnonzero(finite)
    need = max(int(min_inliers), 4)
    if len(idx) < need:
        return _fail(m, f"too few correspondences: {len(idx)} valid of {m}, need at least {need}")

    cam = _camera(K, width, height)
    q2 = p2[idx] + 0.5          # COLMAP pixel convention
    q3 = p3[idx]
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = float(max_error_px)
    est.ransac.min_inlier_ratio = 0.01
    est.ransac.confidence = float(ransac_confidence)
    est.ransac.max_num_trials = int(max_ransac_trials)
    est.ransac.random_seed = int(seed)
    ref = pycolmap.AbsolutePoseRefinementOptions()

    candidates = []
    if refine:
        out = pycolmap.estimate_and_refine_absolute_pose(q2, q3, cam, est, ref, return_covariance=True)
    else:
        out = pycolmap.estimate_absolute_pose(q2, q3, cam, est)
    if out is not None:
        candidates.append((_rigid_to_T(out["cam_from_world"]), np.asarray(out["inlier_mask"], bool).reshape(-1),
                           out.get("covariance")))

    if init_T_cam_world is not None:
        T0 = np.asarray(init_T_cam_world, dtype=np.float64)
        if T0.shape != (4, 4) or not np.all(np.isfinite(T0)):
            raise InputError("init_T_cam_world must be a finite [4,4] matrix")
        in0 = reprojection_errors(T0, p2[idx], q3, K) <= max_error_px
        if in0.sum() >= need:
            rigid0 = pycolmap.Rigid3d(T0[:3, :])
            r0 = pycolmap.refine_absolute_pose(rigid0, q2, q3, in0, cam, ref, return_covariance=True) if refine else None
            T_r = _rigid_to_T(r0["cam_from_world"]) if r0 is not None else T0
            in_r = reprojection_errors(T_r, p2[idx], q3, K) <= max_error_px
            cov_r = r0.get("covariance") if r0 is not None else None
            candidates.append((T_r, in_r, cov_r))

    if not candidates:
        return _fail(m, "RANSAC found no pose consistent with the correspondences")

    def rank(c):
        T, inl, _ = c
        e = reprojection_errors(T, p2[idx], q3, K)[inl]
        return (int(inl.sum()), -float(np.mean(e)) if len(e) else 0.0)

    T, inl_sub, cov = max(candidates, key=rank)
    mask = np.zeros(m, bool)
    mask[idx[inl_sub]] = True
    n_in = int(mask.sum())
    err = reprojection_errors(T, p2[mask], p3[mask], K)
    rmse = float(np.sqrt(np.mean(err ** 2))) if n_in else None
    cov = None if cov is None else np.asarray(cov, dtype=np.float64)

    if n_in < need:
        return _fail(m, f"too few inliers: {n_in} < {need} at {max_error_px:g} px", T, mask, cov, rmse)
    r3 = _spread_ratio(p3[mask])
    r2 = _spread_ratio(p2[mask])
    if r3 < MIN_SPREAD_RATIO or r2 < MIN_SPREAD_RATIO:
        return _fail(m, f"degenerate inlier set: points nearly collinear (spread ratio 3D {r3:.3g}, image {r2:.3g})",
                     T, mask, cov, rmse)
    if refine and (cov is None or not np.all(np.isfinite(cov))):
        return _fail(m, "pose covariance not available or not finite (ill-conditioned solution)", T, mask, cov, rmse)
    return PnPResult(True, T, mask, n_in, cov, None, rmse)
