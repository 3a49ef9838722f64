"""The cpu backend's kernel helpers: tile schedule, visible-set keys, pixel boxes, the own log."""

import numba
import numpy as np
import pytest

from gsmap.render import _kernels as K


@pytest.mark.parametrize("ntiles,nworkers", [(468, 2), (1872, 2), (7, 3), (1, 2), (0, 2), (100, 4)])
def test_schedule_partitions_tiles_and_balances_cost(ntiles, nworkers):
    rng = np.random.default_rng(ntiles)
    cost = rng.integers(0, 500, ntiles).astype(np.int64)
    sched, wstart = K.make_schedule(cost, nworkers)
    assert wstart.shape == (nworkers + 1,) and wstart[0] == 0 and wstart[-1] == ntiles
    assert np.all(np.diff(wstart) >= 0)
    assert sorted(sched.tolist()) == list(range(ntiles))  # every tile exactly once
    loads = [cost[sched[wstart[w]:wstart[w + 1]]] for w in range(nworkers)]
    for load in loads:  # each worker runs its costliest tiles first
        assert np.all(np.diff(load) <= 0)
    if ntiles:  # snake dealing of sorted costs: the workers' totals differ by at most the largest tile
        totals = [int(x.sum()) for x in loads]
        assert max(totals) - min(totals) <= cost.max()


def test_schedule_is_stable_for_equal_costs():
    sched, wstart = K.make_schedule(np.zeros(6, np.int64), 2)
    # positions 0..5 dealt 0,1,1,0,0,1: worker 0 gets tiles 0,3,4, worker 1 tiles 1,2,5
    assert sched.tolist() == [0, 3, 4, 1, 2, 5] and wstart.tolist() == [0, 3, 6]


def test_visible_depth_keys_sort_like_depths():
    rng = np.random.default_rng(0)
    radii = rng.integers(-1, 3, (500, 2)).astype(np.int32)
    rows = np.zeros((500, K.PK), np.float32)
    rows[:, K.P_Z] = rng.uniform(0.01, 80.0, 500).astype(np.float32)
    vis, keys = K.visible_depth_keys(radii, rows)
    np.testing.assert_array_equal(vis, np.flatnonzero(radii[:, 0] > 0))
    assert keys.dtype == np.uint32
    np.testing.assert_array_equal(np.argsort(keys, kind="stable"), np.argsort(rows[vis, K.P_Z], kind="stable"))
    np.testing.assert_array_equal(K.radix_argsort_u32(keys), np.argsort(keys, kind="stable"))


@numba.njit
def _span_round_trip(lo, hi):  # in compiled code: the packed float's bits never pass through Python
    return K._unpack_span(K._pack_span(lo, hi))


def test_packed_pixel_spans_round_trip():
    for lo, hi in [(-1, -1), (-1, 0), (0, 15), (-1, 32767), (37, 12), (32767, 32767), (5, -1), (32767, -1)]:
        assert _span_round_trip(lo, hi) == (lo, hi)


def test_tile_box_is_the_ellipse_box_clamped_to_the_tile():
    """_box reads the pixel spans the projection stored in a row: in every tile they must
    give the box of the float32 extents sqrt(q cov) around the float32 mean, clamped."""
    rng = np.random.default_rng(3)
    n = 400
    xy = np.c_[rng.uniform(-40, 200, n), rng.uniform(-40, 120, n)].astype(np.float32)
    a, c = rng.uniform(0.01, 2.0, n), rng.uniform(0.01, 2.0, n)
    b = rng.uniform(-0.9, 0.9, n) * np.sqrt(a * c)
    conic = np.c_[a, b, c].astype(np.float32)
    op = rng.uniform(0.0, 1.0, n).astype(np.float32)
    rows = np.empty((n, K.PK), np.float32)
    K.rows_from_projection(xy, conic, op, np.ones(n, np.float32), rows)
    A, B, C = conic.T
    detc = A * C - B * B
    q = np.where(op >= K.ALPHA_THR, np.float32(2.0 * np.log(255.0 * op.astype(np.float64))) * np.float32(1.001)
                 + np.float32(0.05), np.float32(0.0)).astype(np.float32)
    ex, ey = np.sqrt(q * C / detc).astype(np.float32), np.sqrt(q * A / detc).astype(np.float32)
    W, H = 160, 96
    checked = 0
    for i in range(n):
        c0g, c1g = np.ceil(xy[i, 0] - ex[i]), np.floor(xy[i, 0] + ex[i])
        r0g, r1g = np.ceil(xy[i, 1] - ey[i]), np.floor(xy[i, 1] + ey[i])
        for x0 in range(0, W, 16):
            for y0 in range(0, H, 16):
                r0, r1, h0, h1 = K._box(rows[i, K.P_BX], rows[i, K.P_BY], x0, x0 + 16, y0, y0 + 16)
                c0, c1 = max(x0, c0g), min(x0 + 15, c1g)
                if c1 < c0:
                    assert h1 <= h0
                    continue
                want = (max(y0, r0g), min(y0 + 15, r1g))
                if want[1] < want[0]:
                    assert r1 < r0  # no rows (the spans are clamped to the image, so the values differ)
                else:
                    assert (r0, r1) == want
                assert (h0, h1) == (0 if c0 < x0 + 8 else 8, 8 if c1 < x0 + 8 else 16)
                checked += r1 >= r0
    assert checked > 100


@numba.njit
def _logs(x):
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        out[i] = K._log_ge1(x[i])
    return out


def test_branch_free_log_matches_libm():
    """The projection's own log (ln(255 o), o in [1/255, 1], sizes the extents and gives log2 o)."""
    x = np.concatenate([np.linspace(1.0, 255.0, 20001), np.geomspace(1.0, 1e6, 5001), [1.0, 2.0, np.sqrt(2.0)]])
    got, want = _logs(x), np.log(x)
    assert np.all(np.abs(got - want) <= 4e-16 * np.maximum(np.abs(want), 1.0))
    assert got[-3] == 0.0
