"""Adaptive density control per node (3DGS's rules): clone small Gaussians and
split large ones whose screen-space positional gradient is high, prune
transparent ones, and periodically reset opacities. Own implementation on CPU
tensors so nodes (each with its own extent) are handled separately."""
from __future__ import annotations

import math

import torch

from gsmap.scene.gaussians import PARAM_NAMES, logit
from gsmap.scene.rotations import quat_to_rotmat


class DensifyStats:
    """Running screen-gradient norms of one node's Gaussians."""

    def __init__(self, n: int):
        self.grad = torch.zeros(n)
        self.count = torch.zeros(n)

    def add(self, g2d: torch.Tensor, radii: torch.Tensor, width: int, height: int,
            idx: torch.Tensor | None = None) -> None:
        """g2d [n,2] gradient w.r.t. pixel means; radii [n] (0 = culled); idx [n]
        the node's Gaussians they belong to (None: all, in order)."""
        vis = radii > 0
        # 3DGS measures the gradient in NDC units: pixels * (W/2, H/2).
        g = (g2d[vis] * torch.tensor([width / 2.0, height / 2.0])).norm(dim=-1)
        rows = torch.nonzero(vis)[:, 0] if idx is None else idx[vis]
        self.grad.index_add_(0, rows, g)
        self.count.index_add_(0, rows, torch.ones_like(g))

    def reset(self, n: int) -> None:
        self.grad = torch.zeros(n)
        self.count = torch.zeros(n)


def _apply(node, opt, keep: torch.Tensor, new_rows: dict[str, torch.Tensor]) -> None:
    p = node.gaussians.params
    n_new = next(iter(new_rows.values())).shape[0] if new_rows else 0
    out = {}
    for k in PARAM_NAMES:
        old = p[k].detach()
        add = new_rows[k] if new_rows else old[:0]
        out[k] = torch.cat([old[keep], add])
    node.gaussians.replace(out)
    for k in PARAM_NAMES:
        opt.replace(f"{node.name}.{k}", node.gaussians.params[k], keep, n_new)
    if hasattr(node, "skin_weights"):
        src = node._new_skin if hasattr(node, "_new_skin") else node.skin_weights[:0]
        node.skin_weights = torch.cat([node.skin_weights[keep], src])


@torch.no_grad()
def densify_and_prune(node, opt, stats: DensifyStats, *, grad_threshold: float, percent_dense: float,
                      prune_opacity: float, budget: int, generator: torch.Generator) -> dict[str, int]:
    """One densification round of one node. `budget`: at most this many new Gaussians."""
    gs = node.gaussians
    p = gs.params
    n = len(gs)
    if n == 0:
        return {"cloned": 0, "split": 0, "pruned": 0}
    avg = stats.grad / stats.count.clamp_min(1)
    cand = avg >= grad_threshold
    smax = p["log_scales"].exp().max(-1).values
    thr = percent_dense * node.extent
    clone = cand & (smax <= thr)
    split = cand & (smax > thr)
    # Keep within budget: the highest gradients first (a split adds 1 net, a clone 1).
    n_want = int(clone.sum() + split.sum())
    if n_want > budget:
        idx = torch.nonzero(cand)[:, 0]
        order = torch.argsort(avg[idx], descending=True)
        allowed = torch.zeros(n, dtype=torch.bool)
        allowed[idx[order[:max(budget, 0)]]] = True
        clone &= allowed
        split &= allowed
    new: dict[str, list[torch.Tensor]] = {k: [] for k in PARAM_NAMES}
    new_skin = []
    if clone.any():
        for k in PARAM_NAMES:
            new[k].append(p[k][clone].detach().clone())
        if hasattr(node, "skin_weights"):
            new_skin.append(node.skin_weights[clone])
    if split.any():
        si = torch.nonzero(split)[:, 0]
        sc = p["log_scales"][si].exp()
        R = quat_to_rotmat(p["quats"][si])
        for _ in range(2):
            z = torch.randn(len(si), 3, generator=generator) * sc
            new["means"].append(p["means"][si] + (R @ z[:, :, None])[..., 0])
            new["log_scales"].append(p["log_scales"][si] - math.log(1.6))
            for k in ("quats", "opacity_logits", "sh0", "shN"):
                new[k].append(p[k][si].detach().clone())
            if hasattr(node, "skin_weights"):
                new_skin.append(node.skin_weights[si])
    op = torch.sigmoid(p["opacity_logits"])
    keep = ~split & (op >= prune_opacity)
    rows = {k: torch.cat(v) for k, v in new.items()} if any(len(v) for v in new.values()) else {}
    if new_skin:
        node._new_skin = torch.cat(new_skin)
    _apply(node, opt, keep, rows)
    if hasattr(node, "_new_skin"):
        del node._new_skin
    stats.reset(len(node.gaussians))
    return {"cloned": int(clone.sum()), "split": int(split.sum()), "pruned": int((~keep).sum() - split.sum())}


@torch.no_grad()
def reset_opacity(node, opt, value: float = 0.01) -> None:
    p = node.gaussians.params["opacity_logits"]
    p.clamp_(max=logit(value))
    opt.reset_moments(f"{node.name}.opacity_logits")
