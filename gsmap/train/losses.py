"""The training loss (paper Eq. 5) and its terms."""
from __future__ import annotations

import torch
import torch.nn.functional as F


def _gauss_window(size: int = 11, sigma: float = 1.5) -> torch.Tensor:
    x = torch.arange(size, dtype=torch.float32) - (size - 1) / 2
    g = torch.exp(-(x ** 2) / (2 * sigma ** 2))
    g = g / g.sum()
    return g


def ssim_map(a: torch.Tensor, b: torch.Tensor, window: int = 11, sigma: float = 1.5) -> torch.Tensor:
    """Per-pixel SSIM of images [H,W,3] in [0,1] (Gaussian window 11, sigma 1.5,
    C1 = 0.01^2, C2 = 0.03^2; zero padding as 3DGS) -> [H,W]."""
    x = a.permute(2, 0, 1)[None]
    y = b.permute(2, 0, 1)[None]
    g = _gauss_window(window, sigma).to(a)
    C = x.shape[1]
    # The five local statistics in one separable blur of a 5C-channel stack (two
    # conv calls instead of ten: the per-call overhead dominated at 621x188).
    stack = torch.cat([x, y, x * x, y * y, x * y], 1)
    wx = g.reshape(1, 1, 1, -1).repeat(5 * C, 1, 1, 1)
    wy = g.reshape(1, 1, -1, 1).repeat(5 * C, 1, 1, 1)
    pad = window // 2
    blurred = F.conv2d(F.conv2d(stack, wx, padding=(0, pad), groups=5 * C), wy, padding=(pad, 0), groups=5 * C)
    mx, my, bxx, byy, bxy = blurred.split(C, 1)
    sxx = bxx - mx * mx
    syy = byy - my * my
    sxy = bxy - mx * my
    C1, C2 = 0.01 ** 2, 0.03 ** 2
    s = ((2 * mx * my + C1) * (2 * sxy + C2)) / ((mx * mx + my * my + C1) * (sxx + syy + C2))
    return s[0].mean(0)


def ssim(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return ssim_map(a, b).mean()


def l1(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a - b).abs().mean()


def depth_loss(depth: torch.Tensor, lidar: torch.Tensor) -> torch.Tensor:
    """Mean relative error |D - D_lidar| / D_lidar over pixels with a LiDAR return (lidar > 0)."""
    m = lidar > 0
    if not bool(m.any()):
        return torch.zeros((), dtype=depth.dtype)
    return ((depth[m] - lidar[m]).abs() / lidar[m]).mean()


def opacity_loss(alpha: torch.Tensor, sky: torch.Tensor) -> torch.Tensor:
    """BCE(O_G, 1 - sky): no Gaussians in the sky, opaque Gaussians elsewhere."""
    target = (~sky).float()
    return F.binary_cross_entropy(alpha.clamp(1e-5, 1 - 1e-5), target)


def anisotropy_loss(log_scales: torch.Tensor, max_ratio: float) -> torch.Tensor:
    """Hinge on the ratio of the largest to the smallest scale of each Gaussian."""
    if log_scales.numel() == 0:
        return torch.zeros(())
    s = log_scales.exp()
    ratio = s.max(-1).values / s.min(-1).values.clamp_min(1e-8)
    return torch.relu(ratio - max_ratio).mean()


def total_loss(rgb: torch.Tensor, gt: torch.Tensor, *, lambda_ssim: float, depth: torch.Tensor | None = None,
               lidar: torch.Tensor | None = None, lambda_depth: float = 0.0, alpha: torch.Tensor | None = None,
               sky: torch.Tensor | None = None, lambda_opacity: float = 0.0,
               reg: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """Eq. 5: (1-λr) L1 + λr (1-SSIM) + λdepth L_depth + λopacity L_opacity + reg.
    Returns (loss, its terms as floats)."""
    lo1 = l1(rgb, gt)
    ls = 1 - ssim(rgb, gt)
    loss = (1 - lambda_ssim) * lo1 + lambda_ssim * ls
    terms = {"l1": float(lo1.detach()), "ssim": float(1 - ls.detach())}
    if lidar is not None and depth is not None and lambda_depth > 0:
        ld = depth_loss(depth, lidar)
        loss = loss + lambda_depth * ld
        terms["depth"] = float(ld.detach())
    if sky is not None and alpha is not None and lambda_opacity > 0:
        lo = opacity_loss(alpha, sky)
        loss = loss + lambda_opacity * lo
        terms["opacity"] = float(lo.detach())
    if reg is not None:
        loss = loss + reg
        terms["reg"] = float(reg.detach())
    return loss, terms
