"""cpu (numba) backend against the dense torch reference: values and gradients.

The reference runs in float64 on the same (float32) inputs, i.e. it is the exact answer
of the same piecewise-smooth function; the float32 cpu backend must be within 1e-5 of it
(values) and within a relative 1e-3 (gradients).  The scenes keep depth gaps far above
float32 resolution so the compositing order is well defined.
"""

import numba
import pytest
import torch

from gsmap.render import Camera, Gaussians, rasterize, render_rgbd
from gsmap.render.reference import composite_reference
from gsmap.render.scenes import edge_case_scene

from render_helpers import assert_grad_close, clone_inputs, leaves, loss_weights, scalar_loss

VAL_ATOL = 1e-5


def ref64(g, cam, **kw):
    """float64 reference render of float32 inputs, returned as float32."""
    gs, c = clone_inputs(g, cam, dtype=torch.float64, requires_grad=False)
    r = rasterize(gs, c, backend="reference", **kw)
    return r


def discontinuity_margin(rr, width, height):
    """Smallest relative distance, over all (pixel, Gaussian) pairs of a float64 reference
    render, from the compositing's discontinuities: alpha = 1/255 (skip), o*G = 0.99
    (clamp) and T_next = 1e-4 (early stop).  Comparisons of two implementations are only
    well defined when this is far above float32 round-off."""
    from gsmap.render.types import ALPHA_MAX, ALPHA_THRESHOLD, T_MIN

    p = rr.info
    vis = p["radii"][0, :, 0] > 0
    m = rr.means2d.detach()[vis]
    c = p["conics"][0].detach()[vis]
    o = p["opacities"][0].detach()[vis]
    z = rr.depths.detach()[vis]
    order = torch.argsort(z)
    m, c, o = m[order], c[order], o[order]
    v, u = torch.meshgrid(torch.arange(height, dtype=m.dtype), torch.arange(width, dtype=m.dtype), indexing="ij")
    dx = m[None, :, 0] - u.reshape(-1, 1)
    dy = m[None, :, 1] - v.reshape(-1, 1)
    pw = 0.5 * (c[:, 0] * dx * dx + c[:, 2] * dy * dy) + c[:, 1] * dx * dy
    raw = o * torch.exp(-pw)
    m_skip = ((raw - ALPHA_THRESHOLD).abs() / ALPHA_THRESHOLD).min()
    m_clamp = ((raw - ALPHA_MAX).abs() / ALPHA_MAX).min()
    a = torch.where(raw >= ALPHA_THRESHOLD, raw.clamp(max=ALPHA_MAX), torch.zeros_like(raw))
    logT = torch.cumsum(torch.log1p(-a), dim=1)
    m_stop = (logT - torch.log(torch.tensor(T_MIN, dtype=m.dtype))).abs().min()
    return min(m_skip.item(), m_clamp.item(), m_stop.item())


def assert_values_close(rc, rr):
    rr = type(rr)(**{k: (v.detach().float() if torch.is_tensor(v) and v.is_floating_point() else v)
                     for k, v in vars(rr).items()})
    torch.testing.assert_close(rc.rgb, rr.rgb, atol=VAL_ATOL, rtol=0)
    torch.testing.assert_close(rc.alpha, rr.alpha, atol=VAL_ATOL, rtol=0)
    # Expected depth is a ratio sum(w z) / sum(w) in metres.  Where alpha is tiny the ratio
    # amplifies float32 round-off of the weights (1e-6 relative in w becomes ~1e-5 in the
    # ratio), so compare the accumulated depth sum(w z) = alpha * depth within 1e-5 of the
    # scene's depth scale, and the ratio itself to 1e-5 relative where alpha > 0.5.
    zscale = rr.depth.max().item()
    torch.testing.assert_close(rc.alpha * rc.depth, rr.alpha * rr.depth, atol=VAL_ATOL * zscale, rtol=0)
    m = rr.alpha > 0.5
    torch.testing.assert_close(rc.depth[m], rr.depth[m], atol=0, rtol=VAL_ATOL)
    assert torch.equal(rc.radii, rr.radii)
    assert torch.equal(rc.alpha == 0, rr.alpha == 0)
    vis = rr.radii > 0
    torch.testing.assert_close(rc.means2d[vis], rr.means2d.detach()[vis], atol=1e-4, rtol=1e-6)
    torch.testing.assert_close(rc.depths, rr.depths.detach(), atol=1e-5, rtol=1e-6)


CASES = [
    dict(seed=0),
    dict(seed=1, sh_degree=3),
    dict(seed=2, sh_degree=1, background=True),
    dict(seed=10, mode="antialiased"),
    dict(seed=4, sh_degree=2, mode="antialiased", background=True),
    # image edges inside a tile's 8-column halves: the last tile's right half 5 columns wide
    # (77), its left half 6 and no right half (70); the pixels' state is read and written
    # per pixel there, a half row at a time elsewhere
    dict(seed=12, width=77, height=45),
    dict(seed=13, width=70, height=37, background=True),
]


def case_scene(case):
    size = {k: case[k] for k in ("width", "height") if k in case}
    return edge_case_scene(case["seed"], sh_degree=case.get("sh_degree"), **size)


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(f"{k}={v}" for k, v in c.items()))
def test_forward_values(case):
    g, cam = case_scene(case)
    bg = torch.tensor([0.1, 0.5, 0.9]) if case.get("background") else None
    mode = case.get("mode", "classic")
    rr = ref64(g, cam, background=bg, mode=mode)
    assert discontinuity_margin(rr, cam.width, cam.height) > 1e-5  # well-posed comparison
    rc = render_rgbd(g, cam, backend="cpu", background=bg, mode=mode)  # no-grad fast path
    assert rr.alpha.max() > 0.9 and rr.info["radii"][0, :, 0].eq(0).sum() >= 10  # opaque parts, culled ones
    assert_values_close(rc, rr)


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(f"{k}={v}" for k, v in c.items()))
def test_gradients(case):
    g, cam = case_scene(case)
    bg = torch.tensor([0.1, 0.5, 0.9]) if case.get("background") else None
    mode = case.get("mode", "classic")
    w = loss_weights(cam.height, cam.width, seed=case["seed"])
    grads, renders = {}, {}
    for be in ("reference", "cpu"):
        gs, c = clone_inputs(g, cam, dtype=torch.float64 if be == "reference" else None)
        r = rasterize(gs, c, backend=be, background=None if bg is None else bg.to(gs.means.dtype), mode=mode)
        r.means2d.retain_grad()
        scalar_loss(r, [t.to(gs.means.dtype) for t in w]).backward()
        grads[be] = {k: v.grad for k, v in leaves(gs, c).items()}
        grads[be]["means2d"] = r.means2d.grad
        renders[be] = r
    assert discontinuity_margin(renders["reference"], cam.width, cam.height) > 1e-5
    assert_values_close(renders["cpu"], renders["reference"])
    for k in grads["reference"]:
        assert_grad_close(grads["cpu"][k], grads["reference"][k], k)
    assert grads["reference"]["T_cam_world"][:3].abs().sum() > 0


def test_empty_images():
    g, cam = edge_case_scene(0)
    bg = torch.tensor([0.2, 0.3, 0.4])
    # nothing at all
    e = Gaussians(*(t[:0] for t in (g.means, g.quats, g.scales, g.opacities, g.colors)))
    for be in ("cpu", "reference"):
        r = rasterize(e, cam, backend=be, background=bg)
        assert r.rgb.shape == (cam.height, cam.width, 3)
        assert torch.all(r.alpha == 0) and torch.all(r.depth == 0)
        torch.testing.assert_close(r.rgb, bg.expand_as(r.rgb))
    # everything behind the camera: gradients exist and are zero
    gs, c = clone_inputs(g, cam)
    T_back = cam.T_cam_world.clone()
    T_back[2, 3] -= 1000.0  # camera 1 km in front of the scene, looking away from it
    c.T_cam_world = T_back.requires_grad_()
    r = rasterize(gs, c, backend="cpu", background=bg)
    assert torch.all(r.alpha == 0) and torch.all(r.radii == 0)
    (r.rgb.sum() + r.depth.sum()).backward()
    assert gs.means.grad is not None and torch.all(gs.means.grad == 0)
    assert torch.all(c.T_cam_world.grad == 0)


def test_grad_path_equals_nograd_path():
    g, cam = edge_case_scene(5, sh_degree=3)
    r0 = render_rgbd(g, cam, backend="cpu")
    gs, c = clone_inputs(g, cam)
    r1 = rasterize(gs, c, backend="cpu")
    torch.testing.assert_close(r1.rgb.detach(), r0.rgb, atol=1e-5, rtol=0)
    torch.testing.assert_close(r1.alpha.detach(), r0.alpha, atol=1e-5, rtol=0)


def test_compositing_kernel_exact_inputs():
    """Same 2D inputs into the numba compositing and the dense reference: the kernel itself
    agrees to float32 round-off (the full-pipeline tests add projection round-off)."""
    from gsmap.render import cpu as C

    g, cam = edge_case_scene(6)
    rr = rasterize(g, cam, backend="reference")
    p = rr.info
    vis = (p["radii"][0, :, 0] > 0)
    xy = rr.means2d.detach()[vis].contiguous()
    conic = p["conics"][0].detach()[vis].contiguous()
    op = p["opacities"][0].detach()[vis].contiguous()
    z = rr.depths.detach()[vis].contiguous()
    rgb = g.colors[vis].contiguous()
    radii = p["radii"][0][vis].contiguous()
    fr = C.frame_from_projection(xy.numpy(), conic.numpy(), op.numpy(), z.numpy(), radii.numpy(),
                                 cam.width, cam.height)
    C._bin(fr, rgb.numpy(), True)  # colours in the order of the visible ones
    C._composite(fr, torch.zeros(3).numpy())
    perm = torch.from_numpy(fr.perm)
    assert torch.equal(torch.sort(perm).values, torch.arange(xy.shape[0]))  # every visible one, once
    geom = torch.cat([conic, op[:, None], z[:, None]], -1)
    xy_l, geom_l, rgb_l = (t.clone().requires_grad_() for t in (xy, geom, rgb))
    out = C._Composite.apply(xy_l, geom_l, rgb_l, None, fr, True)  # True: absgrad
    ref_l = [t.clone().requires_grad_() for t in (xy, conic, op, rgb, z)]
    feat_r = torch.cat([ref_l[3], ref_l[4][:, None]], -1)
    img_r, alpha_r = composite_reference(ref_l[0], ref_l[1], feat_r, ref_l[2], z, radii, cam.width, cam.height)
    depth_r = torch.where(alpha_r > 0, img_r[..., 3] / alpha_r.clamp(min=1e-10), torch.zeros_like(alpha_r))
    torch.testing.assert_close(out[0], img_r[..., :3], atol=2e-6, rtol=5e-6)
    torch.testing.assert_close(out[2], alpha_r, atol=5e-6, rtol=0)
    torch.testing.assert_close(out[1] * out[2], img_r[..., 3], atol=2e-6, rtol=5e-6)  # depth in metres: a few ulp
    w = loss_weights(cam.height, cam.width)
    scalar_loss(type(rr)(out[0], out[1], out[2], None, None, None), w).backward()
    scalar_loss(type(rr)(img_r[..., :3], depth_r, alpha_r, None, None, None), w).backward()
    g_geom = geom_l.grad
    assert_grad_close(xy_l.grad, ref_l[0].grad, "means2d", rel=1e-4)
    assert_grad_close(g_geom[:, :3], ref_l[1].grad, "conics", rel=1e-4)
    assert_grad_close(g_geom[:, 3], ref_l[2].grad, "opacities", rel=1e-4)
    assert_grad_close(rgb_l.grad, ref_l[3].grad, "colors", rel=1e-4)
    assert_grad_close(g_geom[:, 4], ref_l[4].grad, "depth channel", rel=1e-4)
    # sum |.| >= |sum|; the gradient is conic . (sum dx vs, sum dy vs), the absgrad sums |conic . (dx, dy) vs|:
    # the same terms rounded differently, so equality (one pixel) holds to float32 rounding only
    assert xy_l.absgrad.shape == (1, xy.shape[0], 2)
    assert torch.all(xy_l.absgrad[0] >= xy_l.grad.abs() * (1 - 1e-5))


def test_thread_count_does_not_change_forward():
    g, cam = edge_case_scene(7)
    n0 = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        r1 = render_rgbd(g, cam, backend="cpu")
        numba.set_num_threads(n0)
        r2 = render_rgbd(g, cam, backend="cpu")
    finally:
        numba.set_num_threads(n0)
    assert torch.equal(r1.rgb, r2.rgb) and torch.equal(r1.alpha, r2.alpha)


def test_float64_inputs_accepted():
    g, cam = edge_case_scene(8, dtype=torch.float64)
    r = render_rgbd(g, cam, backend="cpu")
    assert r.rgb.dtype == torch.float32 and r.alpha.max() > 0.5


def test_loss_without_alpha_and_absgrad_off_give_the_full_paths_gradients():
    """A loss that leaves alpha out (no dL/dalpha reaches the backward, which then reads no
    alpha gradient) and absgrad off (fewer per-Gaussian sums) give the gradients of the full
    path, where the loss weighs alpha by zero and absgrad is on, bit for bit."""
    g, cam = edge_case_scene(3)
    w_rgb, w_d, _ = loss_weights(cam.height, cam.width)

    def grads(use_alpha, absgrad):
        gs, c = clone_inputs(g, cam)
        r = rasterize(gs, c, backend="cpu", absgrad=absgrad)
        loss = (r.rgb * w_rgb).sum() + 0.1 * (r.depth * w_d).sum()
        if use_alpha:
            loss = loss + 0.0 * r.alpha.sum()
        loss.backward()
        return {k: v.grad for k, v in leaves(gs, c).items()}

    full = grads(True, True)
    assert any(v.abs().max() > 0 for v in full.values())
    for use_alpha, absgrad in ((False, False), (False, True), (True, False)):
        other = grads(use_alpha, absgrad)
        for k in full:
            assert torch.equal(other[k], full[k]), f"{k}: alpha in the loss {use_alpha}, absgrad {absgrad}"


def test_loss_without_alpha_matches_reference():
    g, cam = edge_case_scene(4)
    w_rgb, w_d, _ = loss_weights(cam.height, cam.width)
    out = {}
    for backend, dtype in (("cpu", None), ("reference", torch.float64)):
        gs, c = clone_inputs(g, cam, dtype=dtype)
        r = rasterize(gs, c, backend=backend)
        ((r.rgb * w_rgb).sum() + 0.1 * (r.depth * w_d).sum()).backward()
        out[backend] = leaves(gs, c)
    for k, t in out["cpu"].items():
        assert_grad_close(t.grad, out["reference"][k].grad, k)


@pytest.mark.parametrize("seed", (2, 13))
def test_background_gradient_matches_reference(seed):
    """dL/d background (rgb = acc + T bg) from the forward's per-tile transmittance planes,
    on a scene with partial tiles at the right and bottom edges (seed 13: 70x37)."""
    case = next(c for c in CASES if c["seed"] == seed)
    g, cam = case_scene(case)
    w = loss_weights(cam.height, cam.width, seed=seed)
    grads = {}
    for be, dt in (("reference", torch.float64), ("cpu", torch.float32)):
        gs, c = clone_inputs(g, cam, dtype=dt)
        bg = torch.tensor([0.1, 0.5, 0.9], dtype=dt, requires_grad=True)
        r = rasterize(gs, c, backend=be, background=bg, mode=case.get("mode", "classic"))
        scalar_loss(r, [t.to(dt) for t in w]).backward()
        grads[be] = bg.grad
    assert grads["reference"].abs().min() > 0  # some light passes every channel
    assert_grad_close(grads["cpu"], grads["reference"], "background")
