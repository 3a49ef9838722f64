"""Image and depth metrics of held-out renders."""
from __future__ import annotations

import math

import torch

from gsmap.train.losses import ssim_map


def psnr(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """PSNR in dB of images [H,W,3] in [0,1], optionally over mask [H,W] pixels only
    (nan if the mask is empty)."""
    d = (pred.clamp(0, 1) - gt) ** 2
    if mask is not None:
        if not bool(mask.any()):
            return float("nan")
        d = d[mask]
    mse = float(d.mean())
    return 10 * math.log10(1.0 / max(mse, 1e-12))


def ssim_value(pred: torch.Tensor, gt: torch.Tensor) -> float:
    return float(ssim_map(pred.clamp(0, 1), gt).mean())


def depth_rel_errors(depth: torch.Tensor, ref: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """|D - D_ref| / D_ref at pixels with a finite positive reference (and mask) -> [M]."""
    m = torch.isfinite(ref) & (ref > 0)
    if mask is not None:
        m &= mask
    return (depth[m] - ref[m]).abs() / ref[m]
