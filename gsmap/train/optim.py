"""Adam over named tensors with per-name learning rates, whose state can be
indexed (densification) and saved (checkpoints) by name."""
from __future__ import annotations

import math

import torch


class NamedAdam:
    def __init__(self, params: dict[str, torch.Tensor], lrs: dict[str, float], betas=(0.9, 0.999), eps: float = 1e-15):
        self.params = dict(params)
        self.lrs = dict(lrs)
        self.betas = betas
        self.eps = eps
        self.state: dict[str, dict] = {}

    def zero_grad(self) -> None:
        for p in self.params.values():
            p.grad = None

    @torch.no_grad()
    def step(self, rows: dict[str, torch.Tensor] | None = None) -> None:
        """Adam step. `rows`: name -> row indices that were rendered; only those
        rows (and their moments) are updated, as gsplat's selective Adam does,
        so unseen Gaussians neither drift on stale momentum nor cost time."""
        b1, b2 = self.betas
        rows = rows or {}
        for name, p in self.params.items():
            if p.grad is None:
                continue
            st = self.state.get(name)
            if st is None:
                st = self.state[name] = {"step": 0, "m": torch.zeros_like(p), "v": torch.zeros_like(p)}
            st["step"] += 1
            idx = rows.get(name)
            if idx is not None:
                g = p.grad[idx]
                m = st["m"][idx].mul_(b1).add_(g, alpha=1 - b1)
                v = st["v"][idx].mul_(b2).addcmul_(g, g, value=1 - b2)
                st["m"][idx] = m
                st["v"][idx] = v
                bc1 = 1 - b1 ** st["step"]
                bc2 = 1 - b2 ** st["step"]
                p[idx] = p[idx] - (self.lrs[name] / bc1) * m / ((v / bc2).sqrt_().add_(self.eps))
                continue
            g = p.grad
            st["m"].mul_(b1).add_(g, alpha=1 - b1)
            st["v"].mul_(b2).addcmul_(g, g, value=1 - b2)
            bc1 = 1 - b1 ** st["step"]
            bc2 = 1 - b2 ** st["step"]
            denom = (st["v"] / bc2).sqrt_().add_(self.eps)
            p.addcdiv_(st["m"], denom, value=-self.lrs[name] / bc1)

    def replace(self, name: str, new: torch.Tensor, keep: torch.Tensor | None, n_new: int) -> None:
        """Swap parameter `name` for `new` = cat(old[keep], n_new fresh rows); moments follow."""
        self.params[name] = new
        st = self.state.get(name)
        if st is None:
            return
        for k in ("m", "v"):
            old = st[k][keep] if keep is not None else st[k]
            st[k] = torch.cat([old, torch.zeros((n_new,) + old.shape[1:], dtype=old.dtype)])

    def reset_moments(self, name: str) -> None:
        st = self.state.get(name)
        if st is not None:
            st["m"].zero_()
            st["v"].zero_()


def exp_decay(step: int, total: int, lr0: float, lr1: float) -> float:
    """Log-linear interpolation from lr0 to lr1 over `total` steps (3DGS's means schedule)."""
    t = min(max(step / max(total, 1), 0.0), 1.0)
    return math.exp((1 - t) * math.log(lr0) + t * math.log(lr1))
