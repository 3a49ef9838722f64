"""gsmap's OpenMP defaults (gsmap/__init__.py): importing gsmap before torch gives both
OpenMP runtimes of the process (torch's libgomp and numba's) a bounded spin before their
idle workers sleep, and a user's own settings win."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

_CHILD = textwrap.dedent("""
    import sys
    sys.path.insert(0, {root!r})
    import gsmap
    import numba
    import numpy as np
    import torch

    torch.ones(1000).sum()  # torch's OpenMP runtime

    @numba.njit(parallel=True, cache=False)
    def twice(a):
        for i in numba.prange(a.shape[0]):
            a[i] *= 2.0

    twice(np.ones(64))  # numba's OpenMP layer loads its runtime here
    print("layer", numba.threading_layer())
""")


def _run(env_extra: dict) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    env.update({"OMP_DISPLAY_ENV": "VERBOSE", "NUMBA_THREADING_LAYER": "omp", **env_extra})
    out = subprocess.run([sys.executable, "-c", _CHILD.format(root=str(ROOT))], capture_output=True, text=True,
                         env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out


def _runtime_settings(stderr: str, name: str) -> list[str]:
    """The value of one setting in each OpenMP runtime's display block (libgomp prints one
    block per runtime when it loads)."""
    return [line.split("=", 1)[1].strip().strip("'") for line in stderr.splitlines()
            if line.strip().startswith(name + " =")]


def test_both_openmp_runtimes_spin_briefly_then_sleep():
    out = _run({})
    assert "layer omp" in out.stdout
    assert _runtime_settings(out.stderr, "GOMP_SPINCOUNT") == ["5000", "5000"], out.stderr[-3000:]
    assert _runtime_settings(out.stderr, "OMP_WAIT_POLICY") == ["PASSIVE", "PASSIVE"]


def test_a_users_openmp_settings_are_kept():
    out = _run({"GOMP_SPINCOUNT": "7", "OMP_WAIT_POLICY": "ACTIVE"})
    assert _runtime_settings(out.stderr, "GOMP_SPINCOUNT") == ["7", "7"], out.stderr[-3000:]
    assert _runtime_settings(out.stderr, "OMP_WAIT_POLICY") == ["ACTIVE", "ACTIVE"]
