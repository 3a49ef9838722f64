"""Real spherical harmonics up to degree 3, as 3DGS uses them:
rgb = 0.5 + sum_k sh[k] * Y_k(dir), clamped at 0."""
from __future__ import annotations

import torch

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
      -0.4570457994644658, 1.445305721320277, -0.5900435899266435)


def num_sh(degree: int) -> int:
    return (degree + 1) ** 2


def rgb_to_sh0(rgb: torch.Tensor) -> torch.Tensor:
    """rgb [...,3] in [0,1] -> DC coefficient [...,3]."""
    return (rgb - 0.5) / C0


def sh0_to_rgb(dc: torch.Tensor) -> torch.Tensor:
    return dc * C0 + 0.5


def sh_basis(dirs: torch.Tensor, degree: int) -> torch.Tensor:
    """Real SH basis Y_k(dir) [N,(degree+1)^2] of unit directions [N,3] (3DGS's signs)."""
    x, y, z = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    cols = [torch.full_like(x, C0)]
    if degree >= 1:
        cols += [-C1 * y, C1 * z, -C1 * x]
    if degree >= 2:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        cols += [C2[0] * xy, C2[1] * yz, C2[2] * (2 * zz - xx - yy), C2[3] * xz, C2[4] * (xx - yy)]
        if degree >= 3:
            cols += [C3[0] * y * (3 * xx - yy), C3[1] * xy * z, C3[2] * y * (4 * zz - xx - yy),
                     C3[3] * z * (2 * zz - 3 * xx - 3 * yy), C3[4] * x * (4 * zz - xx - yy),
                     C3[5] * z * (xx - yy), C3[6] * x * (xx - 3 * yy)]
    return torch.stack(cols, 1)


def eval_sh(sh: torch.Tensor, dirs: torch.Tensor, degree: int) -> torch.Tensor:
    """sh [N,K,3], dirs [N,3] unit view directions (camera -> Gaussian) ->
    rgb [N,3] (>= 0), using the first (degree+1)^2 coefficients. One batched
    product, so the backward pass is one op too (slicing sh per coefficient
    would allocate a full-size zero gradient per coefficient)."""
    degree = min(degree, int(round(sh.shape[1] ** 0.5)) - 1)
    k = (degree + 1) ** 2
    if k == 1:
        return torch.clamp(C0 * sh[:, 0] + 0.5, min=0.0)
    # The basis does not need a gradient: directions are detached upstream.
    basis = sh_basis(dirs, degree)
    return torch.clamp(torch.bmm(basis[:, None, :], sh[:, :k]).squeeze(1) + 0.5, min=0.0)
