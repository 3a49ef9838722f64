"""SE(3), quaternions (w, x, y, z), pose errors and interpolation.

Conventions (design §3): `T_a_b` takes points from frame b to frame a,
`p_a = T_a_b @ p_b`. Everything here works on numpy float64 arrays; torch
variants used in differentiable code live next to the code that needs them.
"""
from __future__ import annotations

import numpy as np


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """R [3,3], t [3] -> T [4,4]."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t).reshape(3)
    return T


def invert_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform [...,4,4] without a general matrix inverse."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Ti = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    Ti[..., 3, 3] = 1.0
    return Ti


def transform_points(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """T [4,4], p [N,3] -> [N,3]."""
    p = np.asarray(p)
    return p @ T[:3, :3].T + T[:3, 3]


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """q [...,4] (w,x,y,z), normalised here -> R [...,3,3]."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return R.reshape(q.shape[:-1] + (3, 3))


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """R [...,3,3] -> q [...,4] (w,x,y,z) with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    shape = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    q = np.empty((R.shape[0], 4))
    tr = np.trace(R, axis1=1, axis2=2)
    for i, (Ri, ti) in enumerate(zip(R, tr)):
        if ti > 0:
            s = np.sqrt(ti + 1.0) * 2
            q[i] = [0.25 * s, (Ri[2, 1] - Ri[1, 2]) / s, (Ri[0, 2] - Ri[2, 0]) / s, (Ri[1, 0] - Ri[0, 1]) / s]
        elif Ri[0, 0] > Ri[1, 1] and Ri[0, 0] > Ri[2, 2]:
            s = np.sqrt(1.0 + Ri[0, 0] - Ri[1, 1] - Ri[2, 2]) * 2
            q[i] = [(Ri[2, 1] - Ri[1, 2]) / s, 0.25 * s, (Ri[0, 1] + Ri[1, 0]) / s, (Ri[0, 2] + Ri[2, 0]) / s]
        elif Ri[1, 1] > Ri[2, 2]:
            s = np.sqrt(1.0 + Ri[1, 1] - Ri[0, 0] - Ri[2, 2]) * 2
            q[i] = [(Ri[0, 2] - Ri[2, 0]) / s, (Ri[0, 1] + Ri[1, 0]) / s, 0.25 * s, (Ri[1, 2] + Ri[2, 1]) / s]
        else:
            s = np.sqrt(1.0 + Ri[2, 2] - Ri[0, 0] - Ri[1, 1]) * 2
            q[i] = [(Ri[1, 0] - Ri[0, 1]) / s, (Ri[0, 2] + Ri[2, 0]) / s, (Ri[1, 2] + Ri[2, 1]) / s, 0.25 * s]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return q.reshape(shape + (4,))


def quat_wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.asarray(q)[..., [1, 2, 3, 0]]


def quat_xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return np.asarray(q)[..., [3, 0, 1, 2]]


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K [3,3] of an image resized by (sx, sy), pixel centres at integers:
    u' + 0.5 = (u + 0.5) * sx."""
    K2 = np.array(K, dtype=np.float64)
    K2[0, 0] *= sx
    K2[1, 1] *= sy
    K2[0, 2] = (K2[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K2[1, 2] + 0.5) * sy - 0.5
    return K2


def rot_x(a: float) -> np.ndarray:
    """Rotation by angle a (radians) about x, [3,3]."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation by angle a (radians) about y, [3,3]."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation by angle a (radians) about z, [3,3]."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Axis-angle [3] -> R [3,3] (Rodrigues)."""
    w = np.asarray(w, dtype=np.float64)
    th = np.linalg.norm(w)
    Kx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-12:
        return np.eye(3) + Kx
    Kx = Kx / th
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def so3_log(R: np.ndarray) -> np.ndarray:
    """R [3,3] -> axis-angle [3]."""
    q = rotmat_to_quat(R)
    v = q[1:]
    s = np.linalg.norm(v)
    if s < 1e-12:
        return 2 * v
    return 2 * np.arctan2(s, q[0]) * v / s


def rotation_angle(R: np.ndarray) -> float:
    """Geodesic angle of a rotation [3,3], radians, robust near 0 and pi."""
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    s = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2
    return float(np.arctan2(s, c))


def pose_error(T_world_cam_est: np.ndarray, T_world_cam_gt: np.ndarray) -> tuple[float, float]:
    """(translation error of the camera centre in metres, geodesic rotation error in radians)."""
    dt = float(np.linalg.norm(T_world_cam_est[:3, 3] - T_world_cam_gt[:3, 3]))
    dR = T_world_cam_est[:3, :3].T @ T_world_cam_gt[:3, :3]
    return dt, rotation_angle(dR)


def slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    """Spherical interpolation of unit quaternions (w,x,y,z), a in [0,1]."""
    q0 = np.asarray(q0, float) / np.linalg.norm(q0)
    q1 = np.asarray(q1, float) / np.linalg.norm(q1)
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + a * (q1 - q0)
        return q / np.linalg.norm(q)
    th = np.arccos(d)
    return (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / np.sin(th)


def interpolate_T(T0: np.ndarray, T1: np.ndarray, a: float) -> np.ndarray:
    """Pose between T0 (a=0) and T1 (a=1): slerp on rotation, lerp on translation."""
    q = slerp(rotmat_to_quat(T0[:3, :3]), rotmat_to_quat(T1[:3, :3]), a)
    return make_T(quat_to_rotmat(q), (1 - a) * T0[:3, 3] + a * T1[:3, 3])


def yaw_of(T_world_cam: np.ndarray) -> float:
    """Heading of a camera in a world whose 'up' is -y (camera-2-origin frames):
    angle of the optical axis in the x-z plane, radians."""
    f = T_world_cam[:3, 2]
    return float(np.arctan2(f[0], f[2]))


def is_rigid(T: np.ndarray, tol: float = 1e-4) -> bool:
    """True if T [4,4] is finite with an orthonormal, right-handed rotation."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return bool(np.allclose(R @ R.T, np.eye(3), atol=tol) and np.linalg.det(R) > 0)
