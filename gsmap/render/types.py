"""Data types shared by every renderer backend."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, Optional

import torch
from torch import Tensor

# 3DGS "classic" constants (as gsplat implements them; see docs/benchmarks_render.md).
ALPHA_THRESHOLD = 1.0 / 255.0  # contributions with alpha below this are skipped
ALPHA_MAX = 0.99  # alpha = min(ALPHA_MAX, opacity * exp(-power)); gsplat 1.5.3 uses 0.999
T_MIN = 1e-4  # a pixel stops when its transmittance would fall to or below this
EPS2D = 0.3  # low-pass filter added to the diagonal of every 2D covariance (px^2)
EXTEND_MAX = 3.33  # extent cap in standard deviations (opacity-aware below it)
TILE_SIZE = 16


@dataclass
class Gaussians:
    """World-space 3D Gaussians.

    means:     [N, 3] world coordinates (m)
    quats:     [N, 4] rotation (w, x, y, z); need not be normalised
    scales:    [N, 3] linear standard deviations (already exp'd), > 0
    opacities: [N]    in (0, 1) (already sigmoid'd)
    colors:    [N, 3] RGB in [0, 1], or SH coefficients [N, K, 3] with K = (d+1)^2, d <= 3
               (3DGS convention: rgb = max(0, 0.5 + sum_k sh_k * Y_k(dir)))
    """

    means: Tensor
    quats: Tensor
    scales: Tensor
    opacities: Tensor
    colors: Tensor

    def __len__(self) -> int:
        return int(self.means.shape[0])

    @property
    def device(self) -> torch.device:
        return self.means.device


@dataclass
class Camera:
    """A pinhole camera.

    K:           [3, 3] intrinsics, pixel centres at integer coordinates (KITTI convention)
    T_cam_world: [4, 4] world -> OpenCV camera (x right, y down, z forward); may require grad
    """

    K: Tensor
    T_cam_world: Tensor
    width: int
    height: int
    near: float = 0.01
    far: float = 1e4


@dataclass
class Render:
    """Output of :func:`gsmap.render.rasterize`.

    rgb:     [H, W, 3] colour, with ``(1 - alpha) * background`` added when a background is given
    depth:   [H, W] expected z-depth  sum_i(w_i z_i) / sum_i(w_i)  (gsplat's "ED"), where
             w_i = alpha_i T_i are the compositing weights and z_i the view-space z of the
             Gaussian centre; exactly 0 where alpha == 0
    alpha:   [H, W] accumulated opacity 1 - prod_i(1 - alpha_i)
    means2d: [N, 2] screen-space means (pixel units, integer-centred like K); in the autograd
             graph, so ``means2d.retain_grad()`` before backward gives the densification signal
    radii:   [N] int32 pixel radius (max over x, y), 0 = culled
    depths:  [N] view-space z of every Gaussian centre
    info:    dict in the format gsplat's DefaultStrategy reads (``means2d`` [1, N, 2],
             ``radii`` [1, N, 2], ``width``, ``height``, ``n_cameras``, ``gaussian_ids`` ...)
    """

    rgb: Tensor
    depth: Tensor
    alpha: Tensor
    means2d: Tensor
    radii: Tensor
    depths: Tensor
    info: Dict[str, Any] = field(default_factory=dict)


def infer_sh_degree(colors: Tensor, sh_degree: Optional[int]) -> Optional[int]:
    """None for plain RGB colours [N, 3]; the SH degree for [N, K, 3]."""
    if colors.dim() == 2:
        if sh_degree not in (None, 0) and colors.shape[-1] != 3:
            raise ValueError("colors [N,3] are RGB; pass SH as [N,K,3]")
        return None
    if colors.dim() != 3 or colors.shape[-1] != 3:
        raise ValueError(f"colors must be [N,3] or [N,K,3], got {tuple(colors.shape)}")
    K = colors.shape[1]
    d_max = int(round(K**0.5)) - 1
    if (d_max + 1) ** 2 != K or d_max > 3:
        raise ValueError(f"SH colours need K=(d+1)^2 with d<=3, got K={K}")
    if sh_degree is None:
        return d_max
    if not 0 <= sh_degree <= d_max:
        raise ValueError(f"sh_degree={sh_degree} but colors only hold degree {d_max}")
    return int(sh_degree)
