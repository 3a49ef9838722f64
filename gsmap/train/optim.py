"""Adam over named tensors with per-name learning rates, whose state can be
indexed (densification) and saved (checkpoints) by name.

The step runs in one fused numba kernel per tensor (parallel over rows): the
plain torch version cost ~120 ms per training step at 150k Gaussians with SH
degree 3 (nine indexing ops and five temporaries per tensor), the kernel a
few milliseconds. Tensors the kernel cannot take (not float32, not
contiguous) fall back to the torch formulation, which is the same arithmetic.
"""
from __future__ import annotations

import math

import numba
import numpy as np
import torch


@numba.njit(parallel=True, cache=True, fastmath=False)
def _adam_rows(p, g, m, v, rows, step_size, b1, b2, inv_bc2, eps):   # pragma: no cover - compiled
    """In place on rows `rows` of p, m, v [N, C] (float32) with gradient g [N, C]:
    m = b1 m + (1-b1) g;  v = b2 v + (1-b2) g^2;  p -= step_size * m / (sqrt(v / bc2) + eps)."""
    n_cols = p.shape[1]
    for k in numba.prange(rows.shape[0]):
        r = rows[k]
        for c in range(n_cols):
            gi = g[r, c]
            mi = b1 * m[r, c] + (1.0 - b1) * gi
            vi = b2 * v[r, c] + (1.0 - b2) * gi * gi
            m[r, c] = mi
            v[r, c] = vi
            p[r, c] -= step_size * mi / (math.sqrt(vi * inv_bc2) + eps)


def _as_rows(t: torch.Tensor) -> np.ndarray | None:
    """A [N, C] float32 numpy view sharing memory with t, or None."""
    if t.dtype != torch.float32 or not t.is_contiguous() or t.device.type != "cpu" or t.dim() == 0:
        return None
    return t.detach().numpy().reshape(t.shape[0], -1)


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
            bc1 = 1 - b1 ** st["step"]
            bc2 = 1 - b2 ** st["step"]
            idx = rows.get(name)
            views = [_as_rows(t) for t in (p, p.grad, st["m"], st["v"])]
            if all(x is not None for x in views):
                r = (np.arange(p.shape[0], dtype=np.int64) if idx is None
                     else idx.detach().numpy().astype(np.int64, copy=False))
                _adam_rows(*views, r, np.float32(self.lrs[name] / bc1), np.float32(b1), np.float32(b2),
                           np.float32(1.0 / bc2), np.float32(self.eps))
                continue
            self._step_torch(p, st, idx, bc1, bc2, self.lrs[name])

    def _step_torch(self, p, st, idx, bc1: float, bc2: float, lr: float) -> None:
        b1, b2 = self.betas
        if idx is not None:
            g = p.grad[idx]
            m = st["m"][idx].mul_(b1).add_(g, alpha=1 - b1)
            v = st["v"][idx].mul_(b2).addcmul_(g, g, value=1 - b2)
            st["m"][idx] = m
            st["v"][idx] = v
            p[idx] = p[idx] - (lr / bc1) * m / ((v / bc2).sqrt_().add_(self.eps))
            return
        g = p.grad
        st["m"].mul_(b1).add_(g, alpha=1 - b1)
        st["v"].mul_(b2).addcmul_(g, g, value=1 - b2)
        denom = (st["v"] / bc2).sqrt_().add_(self.eps)
        p.addcdiv_(st["m"], denom, value=-lr / bc1)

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
