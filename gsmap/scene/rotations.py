"""Differentiable rotation helpers in torch (quaternions w,x,y,z)."""
from __future__ import annotations

import torch


def quat_normalize(q: torch.Tensor) -> torch.Tensor:
    return q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a ⊗ b, [...,4] each (broadcasting)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], dim=-1)


def quat_to_rotmat(q: torch.Tensor) -> torch.Tensor:
    """q [...,4] -> R [...,3,3] (normalised first)."""
    w, x, y, z = quat_normalize(q).unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(q.shape[:-1] + (3, 3))


def axis_angle_to_quat(w: torch.Tensor) -> torch.Tensor:
    """Axis-angle [...,3] -> unit quaternion [...,4] (smooth at 0)."""
    th2 = (w * w).sum(-1, keepdim=True)
    th = torch.sqrt(th2 + 1e-20)
    small = th2 < 1e-8
    half = torch.where(small, 0.5 - th2 / 48, torch.sin(th / 2) / th)
    return torch.cat([torch.cos(th / 2), half * w], dim=-1)


def quat_slerp(q0: torch.Tensor, q1: torch.Tensor, a: torch.Tensor | float) -> torch.Tensor:
    """Spherical interpolation of unit quaternions [...,4] with weight a in [0,1]."""
    d = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(d < 0, -q1, q1)
    d = d.abs().clamp(max=1.0)
    a = torch.as_tensor(a, dtype=q0.dtype, device=q0.device)
    if a.dim() < q0.dim():
        a = a.reshape(a.shape + (1,) * (q0.dim() - a.dim()))
    th = torch.acos(d)
    s = torch.sin(th)
    lin = d > 0.9995
    w0 = torch.where(lin, 1 - a, torch.sin((1 - a) * th) / s.clamp_min(1e-12))
    w1 = torch.where(lin, a, torch.sin(a * th) / s.clamp_min(1e-12))
    return quat_normalize(w0 * q0 + w1 * q1)


def axis_angle_to_rotmat(w: torch.Tensor) -> torch.Tensor:
    """Axis-angle [...,3] -> R [...,3,3] (Rodrigues; exact gradient at 0 via Taylor terms)."""
    th2 = (w * w).sum(-1, keepdim=True)
    th = torch.sqrt(th2 + 1e-20)
    small = th2 < 1e-8
    a = torch.where(small, 1 - th2 / 6, torch.sin(th) / th)
    b = torch.where(small, 0.5 - th2 / 24, (1 - torch.cos(th)) / th2.clamp_min(1e-20))
    wx, wy, wz = w.unbind(-1)
    zero = torch.zeros_like(wx)
    Kx = torch.stack([zero, -wz, wy, wz, zero, -wx, -wy, wx, zero], -1).reshape(w.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(Kx.shape)
    return eye + a[..., None] * Kx + b[..., None] * (Kx @ Kx)


def se3_delta(delta: torch.Tensor) -> torch.Tensor:
    """delta [...,6] = (axis-angle, translation) -> T [...,4,4]."""
    R = axis_angle_to_rotmat(delta[..., :3])
    T = torch.zeros(delta.shape[:-1] + (4, 4), dtype=delta.dtype, device=delta.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = delta[..., 3:]
    T[..., 3, 3] = 1
    return T
