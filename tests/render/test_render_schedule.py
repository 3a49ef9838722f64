"""The cpu backend's kernel helpers: tile schedule, visible-set keys, pixel spans, binning, the own log."""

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


# (low, spread): distinct keys over all 32 bits (three passes); depth-like keys that share
# their high bits (two); few values, long runs of equal keys (one); all equal (none)
KEY_SETS = [(0, 2**32), (0x40A00000, 0x02000000), (0x40A00000, 7), (12345, 1)]


@pytest.mark.parametrize("nchunks", [1, 2, 3])
@pytest.mark.parametrize("low,spread", KEY_SETS)
def test_radix_argsort_in_chunks_is_stable(nchunks, low, spread):
    n = 3 * K.SORT_MIN_PER_CHUNK + 11  # enough keys for three chunks
    keys = (low + np.random.default_rng(spread).integers(0, spread, n, dtype=np.uint64)).astype(np.uint32)
    before = keys.copy()
    np.testing.assert_array_equal(K.radix_argsort_u32(keys, nchunks), np.argsort(keys, kind="stable"))
    np.testing.assert_array_equal(keys, before)  # the caller's keys are left as they were


@pytest.mark.parametrize("low,spread,passes", [(0, 2**32, 3), (0x40A00000, 0x02000000, 2), (0x40A00000, 7, 1),
                                               (12345, 1, 0)])
def test_radix_digits_cover_the_bits_that_differ(low, spread, passes):
    keys = (low + np.random.default_rng(1).integers(0, spread, 5000, dtype=np.uint64)).astype(np.uint32)
    p, bits = K._radix_digits(keys)
    assert p == passes
    assert bits <= K.RADIX_MAX_BITS and p * bits >= int(keys.min() ^ keys.max()).bit_length()


@pytest.mark.parametrize("n", [0, 1, 2, 1000])
def test_radix_argsort_small(n):
    keys = np.random.default_rng(n).integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)
    out = K.radix_argsort_u32(keys)
    assert out.dtype == np.int32
    np.testing.assert_array_equal(out, np.argsort(keys, kind="stable"))


@pytest.mark.parametrize("n", [0, 1, K.KEYS_MIN_PER_CHUNK * 3 + 5])
def test_visible_depth_keys_in_chunks_match_one_chunk(n):
    rng = np.random.default_rng(n)
    radii = rng.integers(-1, 3, (n, 2)).astype(np.int32)
    rows = rng.uniform(0.01, 80.0, (n, K.PK)).astype(np.float32)
    vis1, keys1 = K.visible_depth_keys(radii, rows, 1)
    np.testing.assert_array_equal(vis1, np.flatnonzero(radii[:, 0] > 0))
    for nchunks in (2, 3):
        vis, keys = K.visible_depth_keys(radii, rows, nchunks)
        np.testing.assert_array_equal(vis, vis1)
        np.testing.assert_array_equal(keys, keys1)


@numba.njit
def _span_round_trip(lo, hi):  # in compiled code: the packed float's bits never pass through Python
    return K._unpack_span(K._pack_span(lo, hi))


def test_packed_pixel_spans_round_trip():
    for lo, hi in [(-1, -1), (-1, 0), (0, 15), (-1, 32767), (37, 12), (32767, 32767), (5, -1), (32767, -1)]:
        assert _span_round_trip(lo, hi) == (lo, hi)


def _scene_rows(n, W, H, seed):
    """Rows of random projected Gaussians: round, thin and rotated, large (more than 2x2
    tiles), faint, partly or wholly off the image."""
    rng = np.random.default_rng(seed)
    xy = np.c_[rng.uniform(-40, W + 40, n), rng.uniform(-40, H + 40, n)].astype(np.float32)
    sx = np.exp(rng.uniform(np.log(0.4), np.log(40.0), n))
    sy = sx * np.exp(rng.uniform(np.log(0.03), 0.0, n))  # anisotropy up to 33:1
    th = rng.uniform(0, np.pi, n)
    c, s_ = np.cos(th), np.sin(th)
    cov = np.stack([[c * c * sx**2 + s_ * s_ * sy**2, c * s_ * (sx**2 - sy**2)],
                    [c * s_ * (sx**2 - sy**2), s_ * s_ * sx**2 + c * c * sy**2]])
    det = cov[0, 0] * cov[1, 1] - cov[0, 1] ** 2
    conic = np.c_[cov[1, 1] / det, -cov[0, 1] / det, cov[0, 0] / det].astype(np.float32)
    op = rng.uniform(0.002, 1.0, n).astype(np.float32)
    rows = np.empty((n, K.PK), np.float32)
    K.rows_from_projection(xy, conic, op, rng.uniform(1, 80, n).astype(np.float32), rows)
    return rows


def test_binning_lists_every_tile_and_half_row_an_ellipse_reaches():
    """Each intersection carries, per 8-column half of its tile, the rows the compositing
    visits: every pixel where the Gaussian's alpha >= 1/255 must lie in them, every tile
    holding such a pixel must list the Gaussian, in depth order, and no intersection may
    be empty.  The scene has Gaussians of more than 2x2 tiles (found by another path)."""
    W, H = 160, 96
    ntx, nty = W // 16, H // 16
    rows = _scene_rows(400, W, H, seed=5)
    n = rows.shape[0]
    radii = np.full((n, 2), 10000, np.int32)  # tile boxes from the pixel boxes alone
    vis, keys = K.visible_depth_keys(radii, rows)
    order = K.radix_argsort_u32(keys)
    tile_start, ids, slots, spans, perm = K.bin_gaussians(vis, order, rows, radii, np.zeros((0, 3), np.float32),
                                                          False, W, H, ntx, nty, 4)
    np.testing.assert_array_equal(vis[slots], ids)
    rank = np.empty(n, np.int64)
    rank[perm] = np.arange(n)
    lists = {}
    for t in range(ntx * nty):
        seg = slice(tile_start[t], tile_start[t + 1])
        assert np.all(np.diff(rank[ids[seg]]) > 0)  # depth order, each Gaussian once
        for i, sp in zip(ids[seg], spans[seg]):
            assert sp != K.SPAN_NONE
            lists[(int(i), t)] = int(sp)
    px, py = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    wide = 0
    for i in range(n):
        r = rows[i].astype(np.float64)
        dx, dy = r[K.P_MX] - px, r[K.P_MY] - py
        tn = r[K.P_A2] * dx * dx + r[K.P_C2] * dy * dy + r[K.P_B2] * dx * dy
        reach = (tn <= 0) & (tn + r[K.P_LO] >= K.LOG2_ALPHA_THR + 1e-4)  # a hair inside: float32 rounding
        yy, xx = np.nonzero(reach)
        if yy.size and (np.ptp(xx // 16) >= 2 or np.ptp(yy // 16) >= 2):
            wide += 1
        for y, x in zip(yy, xx):
            t = (y // 16) * ntx + x // 16
            assert (i, t) in lists, f"Gaussian {i} reaches pixel ({x}, {y}) but tile {t} does not list it"
            lo, hi = (lists[(i, t)] >> (8 * ((x % 16) // 8))) & 15, (lists[(i, t)] >> (8 * ((x % 16) // 8) + 4)) & 15
            assert lo <= y % 16 <= hi, f"Gaussian {i}: row {y} outside its half's rows [{lo}, {hi}] in tile {t}"
    assert wide >= 20
    assert len(lists) == tile_start[-1]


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
