"""gsmap: Gaussian Splatting maps and monocular relocalization for driving scenes."""
import os as _os

# OpenMP waiting, set before torch or numba load their OpenMP runtime (two separate libgomp
# copies in one process, each with its own worker threads).  An idle worker that spins long
# keeps a core from the other runtime's, or another process's, working threads (two processes
# rendering at once: 29 -> 83 ms per 50k step with a 100k-round spin; libgomp's ACTIVE or its
# default 300k spins are worse); one that sleeps at once (PASSIVE) makes every parallel region pay
# a wake-up, and a training step runs about twenty of them microseconds apart (the torch ops of the
# loss, the numba kernels): 1.1-1.2x on the 50k step alone.  A 5k-round spin (~50 us) gets most of
# that and shares the cores almost as well as PASSIVE (bench/render_omp.py).  GOMP_SPINCOUNT, when
# set, overrides the spin count that OMP_WAIT_POLICY implies.
OPENMP_DEFAULTS = {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "5000"}
for _k, _v in OPENMP_DEFAULTS.items():
    _os.environ.setdefault(_k, _v)

__version__ = "0.1.0"
