"""Integration with gsplat: DefaultStrategy on our output (CPU), and the cuda backend."""

import pytest
import torch

from gsmap.render import Gaussians, rasterize, render_rgbd
from gsmap.render.scenes import edge_case_scene

from render_helpers import assert_grad_close, clone_inputs, leaves, loss_weights, scalar_loss


def _params(g: Gaussians):
    return torch.nn.ParameterDict({
        "means": torch.nn.Parameter(g.means.clone()),
        "scales": torch.nn.Parameter(torch.log(g.scales.clone())),
        "quats": torch.nn.Parameter(g.quats.clone()),
        "opacities": torch.nn.Parameter(torch.logit(g.opacities.clone())),
        "colors": torch.nn.Parameter(g.colors.clone()),
    })


@pytest.mark.parametrize("absgrad", [False, True])
def test_default_strategy_step(absgrad):
    gsplat = pytest.importorskip("gsplat")
    from gsplat.strategy import DefaultStrategy

    g, cam = edge_case_scene(0)
    params = _params(g)
    opts = {k: torch.optim.Adam([p], lr=1e-3) for k, p in params.items()}
    strat = DefaultStrategy(refine_start_iter=0, refine_every=2, reset_every=1000, grow_grad2d=1e-9,
                            absgrad=absgrad, verbose=False)
    strat.check_sanity(params, opts)
    state = strat.initialize_state()
    n0 = params["means"].shape[0]
    for step in range(3):
        gs = Gaussians(params["means"], params["quats"], torch.exp(params["scales"]),
                       torch.sigmoid(params["opacities"]), params["colors"])
        r = rasterize(gs, cam, backend="cpu", absgrad=absgrad)
        r.means2d.retain_grad()  # Render.means2d [N,2] and info["means2d"] [1,N,2] share the grad
        strat.step_pre_backward(params, opts, state, step, r.info)
        loss = (r.rgb - 0.5).abs().mean() + 0.01 * r.depth.mean()
        loss.backward()
        if step == 0:
            key = r.info["means2d"]
            grad = key.absgrad if absgrad else key.grad
            assert grad is not None and grad.shape == (1, n0, 2)
            assert hasattr(key, "absgrad") == absgrad  # computed only when asked for, as gsplat
            vis = r.radii > 0
            assert grad[0, vis].abs().sum() > 0 and torch.all(grad[0, ~vis] == 0)
            if not absgrad:
                torch.testing.assert_close(grad[0], r.means2d.grad)
        strat.step_post_backward(params, opts, state, step, r.info, packed=False)
        if step == 0:
            assert state["grad2d"].shape == (n0,) and (state["count"] > 0).sum() == (r.radii > 0).sum()
        for o in opts.values():
            o.step()
            o.zero_grad()
    assert params["means"].shape[0] > n0  # grew (duplicate/split) with the tiny threshold


def test_absgrad_dominates_grad():
    g, cam = edge_case_scene(1)
    grads = {}
    for absgrad in (True, False):
        gs, c = clone_inputs(g, cam)
        r = rasterize(gs, c, backend="cpu", absgrad=absgrad)
        m = r.info["means2d"]
        m.retain_grad()
        scalar_loss(r, loss_weights(cam.height, cam.width)).backward()
        assert hasattr(m, "absgrad") == absgrad
        if absgrad:
            assert m.absgrad.shape == m.grad.shape and torch.all(m.absgrad + 1e-6 >= m.grad.abs())
            assert m.absgrad.abs().sum() > m.grad.abs().sum()  # sums of |.| exceed |sums| somewhere
        grads[absgrad] = m.grad, gs.means.grad, gs.opacities.grad
    for a, b in zip(grads[True], grads[False]):  # the flag changes no gradient
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)


needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")


@needs_cuda
@pytest.mark.parametrize("sh_degree", [None, 3])
def test_cuda_matches_cpu_and_reference(sh_degree):
    # opacities <= 0.95 keep o*G below both alpha clamps (ours 0.99, gsplat 0.999)
    g, cam = edge_case_scene(2, sh_degree=sh_degree)
    g.opacities = g.opacities.clamp(max=0.95)
    bg = torch.tensor([0.1, 0.2, 0.3])
    rr = render_rgbd(g, cam, backend="reference", background=bg)
    rc = render_rgbd(g, cam, backend="cpu", background=bg)
    gc = Gaussians(*(t.cuda() for t in (g.means, g.quats, g.scales, g.opacities, g.colors)))
    from gsmap.render import Camera

    camc = Camera(cam.K.cuda(), cam.T_cam_world.cuda(), cam.width, cam.height, cam.near, cam.far)
    ru = render_rgbd(gc, camc, backend="cuda", background=bg.cuda())
    for r in (rr, rc):
        torch.testing.assert_close(ru.rgb.cpu(), r.rgb, atol=1e-4, rtol=0)
        torch.testing.assert_close(ru.alpha.cpu(), r.alpha, atol=1e-4, rtol=0)
        m = r.alpha > 0.5
        torch.testing.assert_close(ru.depth.cpu()[m], r.depth[m], atol=0, rtol=1e-4)
    assert torch.equal(ru.radii.cpu() > 0, rr.radii > 0)


@needs_cuda
def test_cuda_gradients_match_reference():
    g, cam = edge_case_scene(3)
    g.opacities = g.opacities.clamp(max=0.95)
    w = loss_weights(cam.height, cam.width)
    grads = {}
    for be in ("reference", "cuda"):
        gs, c = clone_inputs(g, cam)
        if be == "cuda":
            gs = Gaussians(*(t.detach().cuda().requires_grad_() for t in (gs.means, gs.quats, gs.scales,
                                                                         gs.opacities, gs.colors)))
            c.T_cam_world = c.T_cam_world.detach().cuda().requires_grad_()
            c.K = c.K.cuda()
        r = rasterize(gs, c, backend=be)
        scalar_loss(r, [t.to(r.rgb.device) for t in w]).backward()
        grads[be] = {k: v.grad.cpu() for k, v in leaves(gs, c).items()}
    for k in grads["reference"]:
        assert_grad_close(grads["cuda"][k], grads["reference"][k], k, rel=1e-2)
