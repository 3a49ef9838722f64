"""The cpu backend's tile schedule and visible-set helpers (numba kernels)."""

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
