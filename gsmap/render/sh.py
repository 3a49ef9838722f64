"""Real spherical harmonics up to degree 3 (3DGS / gsplat convention)."""

from __future__ import annotations

import torch
from torch import Tensor

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


def eval_sh(degree: int, sh: Tensor, dirs: Tensor) -> Tensor:
    """sum_k sh[:, k] * Y_k(dir) for k < (degree+1)^2.

    sh:   [N, K, 3] coefficients
    dirs: [N, 3] viewing directions (camera centre -> Gaussian), need not be normalised
    returns [N, 3]; add 0.5 and clamp at 0 for the 3DGS colour.
    """
    out = C0 * sh[:, 0]
    if degree == 0:
        return out
    d = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    x, y, z = d[:, 0:1], d[:, 1:2], d[:, 2:3]
    out = out - C1 * y * sh[:, 1] + C1 * z * sh[:, 2] - C1 * x * sh[:, 3]
    if degree == 1:
        return out
    xx, yy, zz = x * x, y * y, z * z
    xy, yz, xz = x * y, y * z, x * z
    out = (
        out
        + C2[0] * xy * sh[:, 4]
        + C2[1] * yz * sh[:, 5]
        + C2[2] * (2.0 * zz - xx - yy) * sh[:, 6]
        + C2[3] * xz * sh[:, 7]
        + C2[4] * (xx - yy) * sh[:, 8]
    )
    if degree == 2:
        return out
    out = (
        out
        + C3[0] * y * (3.0 * xx - yy) * sh[:, 9]
        + C3[1] * xy * z * sh[:, 10]
        + C3[2] * y * (4.0 * zz - xx - yy) * sh[:, 11]
        + C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[:, 12]
        + C3[4] * x * (4.0 * zz - xx - yy) * sh[:, 13]
        + C3[5] * z * (xx - yy) * sh[:, 14]
        + C3[6] * x * (xx - 3.0 * yy) * sh[:, 15]
    )
    return out


def camera_center(T_cam_world: Tensor) -> Tensor:
    """World position of the camera centre, -R^T t (differentiable)."""
    R = T_cam_world[:3, :3]
    t = T_cam_world[:3, 3]
    return -(R.transpose(0, 1) @ t)


def gaussian_rgb(colors: Tensor, means: Tensor, T_cam_world: Tensor, sh_degree) -> Tensor:
    """[N,3] RGB from plain colours or SH (0.5 + SH, clamped at 0)."""
    if sh_degree is None:
        return colors
    dirs = means - camera_center(T_cam_world)[None, :]
    return torch.clamp_min(eval_sh(sh_degree, colors, dirs) + 0.5, 0.0)
