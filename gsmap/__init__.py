"""gsmap: Gaussian Splatting maps and monocular relocalization for driving scenes."""
import os as _os

# torch's and numba's OpenMP threads spin-wait by default and steal the cores from
# each other (measured: one fwd+bwd 4.1 s -> 1.7 s CPU with PASSIVE); must be set
# before torch or numba load their OpenMP runtime.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
