"""A set of trainable Gaussians in one node's local frame.

Parameters (map-store layout, design §6): means [N,3], quats [N,4] (w,x,y,z),
log_scales [N,3], opacity_logits [N], SH split into sh0 [N,1,3] (DC) and
shN [N,K-1,3] so they can get different learning rates (as 3DGS does).
"""
from __future__ import annotations

import math

import numpy as np
import torch

from gsmap.scene.sh import num_sh, rgb_to_sh0

PARAM_NAMES = ("means", "quats", "log_scales", "opacity_logits", "sh0", "shN")


def knn_scales(xyz: np.ndarray, k: int = 3, min_scale: float = 0.01, max_scale: float = 5.0) -> np.ndarray:
    """Initial isotropic scale per point [N]: mean distance to its k nearest
    neighbours (as 3DGS), clipped so isolated points do not become huge."""
    from scipy.spatial import cKDTree

    n = len(xyz)
    if n < 2:
        return np.full(n, min_scale * 10)
    kk = min(k + 1, n)
    d, _ = cKDTree(xyz).query(xyz, k=kk, workers=2)
    d = np.asarray(d).reshape(n, kk)[:, 1:]
    return np.clip(d.mean(axis=1), min_scale, max_scale)


def logit(p: float) -> float:
    return math.log(p / (1 - p))


class GaussianSet:
    """Trainable Gaussians: a dict of leaf tensors (requires_grad) keyed by PARAM_NAMES."""

    def __init__(self, params: dict[str, torch.Tensor]):
        self.params = {k: params[k].detach().float().contiguous().requires_grad_(True) for k in PARAM_NAMES}

    @classmethod
    def from_points(cls, xyz: np.ndarray, rgb: np.ndarray, *, sh_degree: int = 3,
                    init_opacity: float = 0.1, scales: np.ndarray | None = None) -> "GaussianSet":
        """xyz [N,3], rgb [N,3] in [0,1] -> isotropic Gaussians with kNN scales."""
        n = len(xyz)
        s = knn_scales(xyz) if scales is None else np.asarray(scales, dtype=np.float64)
        quats = torch.zeros(n, 4)
        quats[:, 0] = 1
        k = num_sh(sh_degree)
        return cls({
            "means": torch.as_tensor(xyz, dtype=torch.float32),
            "quats": quats,
            "log_scales": torch.log(torch.as_tensor(s, dtype=torch.float32)).reshape(n, 1).repeat(1, 3),
            "opacity_logits": torch.full((n,), logit(init_opacity)),
            "sh0": rgb_to_sh0(torch.as_tensor(rgb, dtype=torch.float32)).reshape(n, 1, 3),
            "shN": torch.zeros(n, k - 1, 3),
        })

    @classmethod
    def from_tensors(cls, d: dict[str, torch.Tensor]) -> "GaussianSet":
        """Map-store layout (means, quats, log_scales, opacity_logits, sh [N,K,3])."""
        sh = d["sh"].float()
        return cls({"means": d["means"], "quats": d["quats"], "log_scales": d["log_scales"],
                    "opacity_logits": d["opacity_logits"], "sh0": sh[:, :1], "shN": sh[:, 1:]})

    def to_tensors(self) -> dict[str, torch.Tensor]:
        p = {k: v.detach().contiguous() for k, v in self.params.items()}
        return {"means": p["means"], "quats": p["quats"], "log_scales": p["log_scales"],
                "opacity_logits": p["opacity_logits"], "sh": torch.cat([p["sh0"], p["shN"]], 1).contiguous()}

    def __len__(self) -> int:
        return int(self.params["means"].shape[0])

    @property
    def sh_degree(self) -> int:
        return int(round(math.sqrt(self.params["shN"].shape[1] + 1))) - 1

    # Convenience views (activated).
    @property
    def means(self) -> torch.Tensor:
        return self.params["means"]

    @property
    def quats(self) -> torch.Tensor:
        return self.params["quats"]

    @property
    def scales(self) -> torch.Tensor:
        return torch.exp(self.params["log_scales"])

    @property
    def opacities(self) -> torch.Tensor:
        return torch.sigmoid(self.params["opacity_logits"])

    @property
    def sh(self) -> torch.Tensor:
        return torch.cat([self.params["sh0"], self.params["shN"]], 1)

    def replace(self, params: dict[str, torch.Tensor]) -> None:
        """Swap in new leaf tensors (after densification)."""
        self.params = {k: params[k].detach().contiguous().requires_grad_(True) for k in PARAM_NAMES}
