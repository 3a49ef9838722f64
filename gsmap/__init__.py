"""gsmap: Gaussian Splatting maps and monocular relocalization for driving scenes."""
import os as _os

# OpenMP waiting, set before torch or numba load their OpenMP runtime (two separate libgomp
# copies in one process, each with its own worker threads).  Spinning without bound (libgomp's
# ACTIVE, or its default 300k spins) lets one runtime's idle workers take the cores from the
# other's (measured: one fwd+bwd 4.1 s -> 1.7 s CPU with PASSIVE); sleeping at once (PASSIVE)
# makes every parallel region pay a wake-up, and a training step runs about twenty of them (torch
# ops of the loss, the numba kernels) microseconds apart: a 50k fwd+bwd step at 621x188 took
# 1.2x as long (bench/render_omp.py).  So: spin about 100k rounds (~1 ms), then sleep.
# GOMP_SPINCOUNT, when set, overrides the spin count that OMP_WAIT_POLICY implies.
OPENMP_DEFAULTS = {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "100000"}
for _k, _v in OPENMP_DEFAULTS.items():
    _os.environ.setdefault(_k, _v)

__version__ = "0.1.0"
