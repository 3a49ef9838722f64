"""The eight- and sixteen-lane vectors of the compositing kernels (gsmap/render/_simd.py) against numpy."""

import numba
import numpy as np
import pytest

from gsmap.render import _kernels as K
from gsmap.render import rasterize, render_rgbd
from gsmap.render._simd import (scalar_only, vabs, vany, vexp2_int, vfold, vlane_rows16, vlanes, vload, vload3,
                                vload16, vmax, vmaxlane, vmin, vrint, vselect, vsplat, vsplat16, vsplat_like, vstore,
                                vstore3, vsum, vsum8)
from gsmap.render.scenes import edge_case_scene

from render_helpers import clone_inputs


def _lanewise_kernel(load, splat, n):
    @numba.njit
    def lanewise(x, y, out):  # out [11, n]: one row per operation, on the n lanes at x[3:3+n], y[3:3+n]
        a = load(x, 3)  # unaligned
        b = load(y, 3)
        vstore(out, 0, a + b)
        vstore(out, n, a - b)
        vstore(out, 2 * n, a * b)
        vstore(out, 3 * n, a / b)
        vstore(out, 4 * n, vmin(a, b))
        vstore(out, 5 * n, vmax(a, b))
        vstore(out, 6 * n, vselect((a < b) & (b >= splat(0.0)), a, b))
        vstore(out, 7 * n, vselect((a <= b) & (a > splat(-1.0)), vabs(a), splat(7)))
        vstore(out, 8 * n, vrint(a * splat(np.float32(3.0))))
        vstore(out, 9 * n, vexp2_int(vrint(b * splat(np.float32(40.0)))))
        vstore(out, 10 * n, vsplat_like(np.float32(2.5), a) - b)
    return lanewise


@pytest.mark.parametrize("n", [8, 16])
def test_lanewise_operations_match_numpy(n):
    load, splat = (vload, vsplat) if n == 8 else (vload16, vsplat16)
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, 24).astype(np.float32)
    y = rng.uniform(-2, 2, 24).astype(np.float32)
    y[5] = x[5]  # a tie: <= and >= hold, < does not
    out = np.zeros(11 * n, np.float32)
    _lanewise_kernel(load, splat, n)(x, y, out)
    a, b = x[3:3 + n], y[3:3 + n]
    rows = out.reshape(11, n)
    np.testing.assert_array_equal(rows[0], a + b)
    np.testing.assert_array_equal(rows[1], a - b)
    np.testing.assert_array_equal(rows[2], a * b)
    np.testing.assert_allclose(rows[3], a / b, rtol=1e-6)
    np.testing.assert_array_equal(rows[4], np.minimum(a, b))
    np.testing.assert_array_equal(rows[5], np.maximum(a, b))
    np.testing.assert_array_equal(rows[6], np.where((a < b) & (b >= 0), a, b))
    np.testing.assert_array_equal(rows[7], np.where((a <= b) & (a > -1), np.abs(a), 7))
    np.testing.assert_array_equal(rows[8], np.rint(a * np.float32(3.0)))
    np.testing.assert_array_equal(rows[9], np.exp2(np.rint(b * np.float32(40.0))).astype(np.float32))
    np.testing.assert_array_equal(rows[10], np.float32(2.5) - b)


@numba.njit
def _sixteen(x, out):
    v = vload16(x, 1)
    vstore(out, 0, vfold(v))  # lanes j + j + 8
    vstore(out, 8, vlane_rows16())
    out[24] = vsum(v)
    vstore(out, 32, K.vexp2_clamped(v * vsplat16(np.float32(-20.0))))
    vstore(out, 48, K.vexp2_clamped(vload(x, 1) * vsplat(np.float32(-20.0))))
    vstore(out, 56, K.vexp2_clamped(vload(x, 9) * vsplat(np.float32(-20.0))))


def test_sixteen_lanes_fold_rows_sum_and_exp2_as_eight():
    x = np.random.default_rng(3).uniform(-1, 8, 20).astype(np.float32)
    out = np.zeros(64, np.float32)
    _sixteen(x, out)
    v = x[1:17]
    np.testing.assert_allclose(out[:8], v[:8] + v[8:], rtol=1e-6)
    np.testing.assert_array_equal(out[8:24], [0.0] * 8 + [1.0] * 8)
    np.testing.assert_allclose(out[24], v.astype(np.float64).sum(), rtol=1e-5)
    np.testing.assert_array_equal(out[32:48], out[48:64])  # the same polynomial in 16 lanes as in 8
    np.testing.assert_allclose(out[32:48], np.exp2(np.clip(v * np.float32(-20.0), -126, 0)), rtol=2e-7)


@numba.njit
def _listed(x, out):  # vectors as list items: numba's memory, 4-byte aligned (once crashed the process)
    vs = [vload(x, 8 * j) for j in range(8)]
    vstore(out, 0, vsum8(vs[0], vs[1], vs[2], vs[3], vs[4], vs[5], vs[6], vs[7]))
    for j in range(8):
        out[8 + j] = vsum(vs[j])


@numba.njit
def _sums(x, out):
    vstore(out, 0, vsum8(vload(x, 0), vload(x, 8), vload(x, 16), vload(x, 24), vload(x, 32), vload(x, 40),
                         vload(x, 48), vload(x, 56)))
    for j in range(8):
        out[8 + j] = vsum(vload(x, 8 * j))


@pytest.mark.parametrize("kernel", [_sums, _listed])
def test_lane_sums_match_numpy(kernel):
    x = np.random.default_rng(1).uniform(-1, 1, 64).astype(np.float32)
    out = np.zeros(16, np.float32)
    kernel(x, out)
    want = x.astype(np.float64).reshape(8, 8).sum(1)
    np.testing.assert_allclose(out[:8], want, rtol=0, atol=1e-6)  # eight lane sums, one vector
    np.testing.assert_allclose(out[8:], want, rtol=0, atol=1e-6)


@numba.njit
def _exp2_both(t, out):
    vstore(out, 0, K.vexp2_clamped(vload(t, 0)))
    for i in range(8):
        out[8 + i] = K.exp2_unclamped(min(max(t[i], K.T_LO), K.ZERO))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vector_exp2_equals_the_scalar_one(seed):
    t = np.random.default_rng(seed).uniform(-140.0, 5.0, 8).astype(np.float32)  # clamped at both ends too
    out = np.zeros(16, np.float32)
    _exp2_both(t, out)
    np.testing.assert_array_equal(out[:8], out[8:])
    np.testing.assert_allclose(out[:8], np.exp2(np.clip(t, -126, 0)), rtol=2e-7)


@numba.njit
def _exp2_unclamped_both(t, out):
    vstore(out, 0, K.vexp2_unclamped(vload16(t, 0)))
    for i in range(16):
        out[16 + i] = K.exp2_unclamped(t[i])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_unclamped_vector_exp2_equals_the_scalar_one_in_range(seed):
    """The forward's exponential: the scalar polynomial and exponent bits in every lane (to the
    ulp that fused multiply-adds may change), for the compositing's range (log2 alpha from
    log2(1/255) to 0) and well beyond it."""
    t = np.random.default_rng(seed).uniform(-120.0, 120.0, 16).astype(np.float32)
    t[:4] = [0.0, -8.0, K.LOG2_ALPHA_THR, -0.5]
    out = np.zeros(32, np.float32)
    _exp2_unclamped_both(t, out)
    np.testing.assert_allclose(out[:16], out[16:], rtol=1.2e-7, atol=0)
    np.testing.assert_allclose(out[:16], np.exp2(t.astype(np.float64)), rtol=2e-7)


@numba.njit
def _image_io(x, rgb_out, back):  # the compositing's image loads and stores
    vstore3(rgb_out, 3, vload(x, 1), vload(x, 9), vload(x, 17))  # unaligned, as an [H,W,3] row
    r, g, b = vload3(rgb_out, 3)
    vstore(back, 0, r)
    vstore(back, 8, g)
    vstore(back, 16, b)
    vstore(back, 24, vlanes())
    return vmaxlane(vload(x, 5))


def test_image_loads_and_stores():
    rng = np.random.default_rng(2)
    x = rng.uniform(-3, 3, 32).astype(np.float32)
    rgb_out = np.full(30, np.nan, np.float32)
    back = np.zeros(32, np.float32)
    m = _image_io(x, rgb_out, back)
    np.testing.assert_array_equal(rgb_out[3:27].reshape(8, 3), np.stack([x[1:9], x[9:17], x[17:25]], 1))
    assert np.isnan(rgb_out[:3]).all() and np.isnan(rgb_out[27:]).all()  # nothing written outside
    np.testing.assert_array_equal(back[:24].reshape(3, 8), np.stack([x[1:9], x[9:17], x[17:25]]))
    np.testing.assert_array_equal(back[24:32], np.arange(8))
    assert m == x[5:13].max()


@numba.njit
def _mask_or_any(x, y, t):
    a, b = vload16(x, 0), vload16(y, 0)
    m = (a > vsplat16(t)) | (b > vsplat16(t))
    vstore(x, 16, vselect(m, vsplat16(1.0), vsplat16(0.0)))
    return vany(m), vany(a > vsplat16(t)), vany((a > vsplat16(t)) & (b > vsplat16(t)))


@pytest.mark.parametrize("seed", range(4))
def test_mask_or_and_any(seed):
    rng = np.random.default_rng(seed)
    x = np.zeros(32, np.float32)
    x[:16] = rng.uniform(-1, 1, 16)
    y = rng.uniform(-1, 1, 16).astype(np.float32)
    for t in (-2.0, 0.5, 0.9, 2.0):
        either, first, both = _mask_or_any(x, y, np.float32(t))
        ma, mb = x[:16] > np.float32(t), y > np.float32(t)
        np.testing.assert_array_equal(x[16:], (ma | mb).astype(np.float32))
        assert (either, first, both) == ((ma | mb).any(), ma.any(), (ma & mb).any())


def test_scalar_only_returns_its_value():
    @numba.njit(cache=False)
    def through(x, y):
        return scalar_only(x), scalar_only(y)

    assert through(np.int64(-7), np.float32(1.5)) == (-7, np.float32(1.5))
    assert through(2**40 + 3, -0.25) == (2**40 + 3, -0.25)

    @numba.njit(cache=False)
    def indexed(a, idx, out):  # out[j] = 2 a[idx[j], 1] + 1
        for j in range(idx.shape[0]):
            out[j] = np.float32(2.0) * a[scalar_only(idx[j]), 1] + np.float32(1.0)

    rng = np.random.default_rng(0)
    a = rng.standard_normal((500, 3)).astype(np.float32)
    idx = rng.integers(0, 500, 1001)
    out = np.empty(idx.shape[0], np.float32)
    indexed(a, idx, out)
    np.testing.assert_array_equal(out, np.float32(2.0) * a[idx, 1] + np.float32(1.0))


def test_projection_kernels_load_their_inputs_without_gathers():
    """The projection and its VJP read each Gaussian's inputs through scalar_only: without it
    LLVM makes those loads AVX-512 gathers here (11 in project_nograd, 19 in project_bwd on
    Zen 5), which were 1.8x slower than one load per lane. On a CPU without gathers the test
    holds trivially."""
    g, cam = edge_case_scene(0)
    gs, c = clone_inputs(g, cam)
    r = rasterize(gs, c, backend="cpu")
    (r.rgb.sum() + r.depth.sum()).backward()
    render_rgbd(g, cam, backend="cpu")  # the no-grad path: project_nograd
    for kernel in (K.project_nograd, K.project_bwd):
        assert kernel.signatures, kernel.__name__
        opts = {k: v for k, v in kernel.targetoptions.items() if k != "nopython"}
        fresh = numba.njit(kernel.py_func, **{**opts, "cache": False})  # cached code has no asm
        fresh.compile(kernel.signatures[0])
        asm = fresh.inspect_asm(fresh.signatures[0]).lower()
        assert "gather" not in asm, f"{kernel.__name__}: {asm.count('gather')} gather instructions"
