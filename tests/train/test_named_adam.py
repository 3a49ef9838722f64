"""NamedAdam: the fused numba step equals the textbook Adam update (torch formulation)."""
import numpy as np
import pytest
import torch

from gsmap.train.optim import NamedAdam


def reference_adam(p, grads, lr, rows_per_step, betas=(0.9, 0.999), eps=1e-15):
    p = p.clone().double()
    m, v = torch.zeros_like(p), torch.zeros_like(p)
    for t, (g, rows) in enumerate(zip(grads, rows_per_step), start=1):
        g = g.double()
        sel = torch.arange(len(p)) if rows is None else rows
        m[sel] = betas[0] * m[sel] + (1 - betas[0]) * g[sel]
        v[sel] = betas[1] * v[sel] + (1 - betas[1]) * g[sel] ** 2
        mhat = m[sel] / (1 - betas[0] ** t)
        vhat = v[sel] / (1 - betas[1] ** t)
        p[sel] = p[sel] - lr * mhat / (vhat.sqrt() + eps)
    return p


@pytest.mark.parametrize("shape", [(50,), (50, 3), (50, 16, 3)])
@pytest.mark.parametrize("sparse", [False, True])
def test_fused_step_matches_reference(shape, sparse):
    gen = torch.Generator().manual_seed(3)
    p0 = torch.randn(shape, generator=gen)
    grads = [torch.randn(shape, generator=gen) * 0.1 for _ in range(5)]
    rows = [torch.randperm(shape[0], generator=gen)[:20].sort().values if sparse else None for _ in range(5)]
    p = p0.clone().requires_grad_(True)
    opt = NamedAdam({"x": p}, {"x": 1e-2})
    for g, r in zip(grads, rows):
        p.grad = g.clone()
        opt.step({"x": r} if r is not None else None)
    ref = reference_adam(p0, grads, 1e-2, rows)
    assert torch.allclose(p.detach().double(), ref, atol=1e-6, rtol=1e-5)
    if sparse:   # rows never selected keep their value and zero moments
        touched = torch.zeros(shape[0], dtype=torch.bool)
        for r in rows:
            touched[r] = True
        assert torch.equal(p.detach()[~touched], p0[~touched])
        assert torch.count_nonzero(opt.state["x"]["m"][~touched]) == 0
    assert opt.state["x"]["step"] == 5


def test_float64_and_noncontiguous_fall_back_to_the_same_update():
    gen = torch.Generator().manual_seed(5)
    p0 = torch.randn(30, 4, generator=gen, dtype=torch.float64)
    g = torch.randn(30, 4, generator=gen, dtype=torch.float64)
    p = p0.clone().requires_grad_(True)
    opt = NamedAdam({"x": p}, {"x": 1e-3})
    p.grad = g.t().contiguous().t()     # non-contiguous gradient
    opt.step()
    ref = reference_adam(p0, [g], 1e-3, [None])
    assert torch.allclose(p.detach(), ref, atol=1e-12)


def test_skips_parameters_without_gradient():
    p = torch.ones(4, 2, requires_grad=True)
    opt = NamedAdam({"x": p}, {"x": 0.1})
    opt.step()
    assert torch.equal(p.detach(), torch.ones(4, 2)) and "x" not in opt.state
