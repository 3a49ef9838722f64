"""Thread settings for training on a shared CPU.

OpenMP worker threads spin-wait after every parallel region by default; with
numba's OpenMP layer and other processes on the same cores that made a training
step 4x slower in wall time and 5x in CPU time (measured on the 2-core dev box:
8.3 s -> 2.1 s per 621x188 step with 100k Gaussians). So: numba's
`workqueue` layer (or passive OpenMP waiting), and a single torch thread
(the rasterizer's numba kernels do the parallel work).
"""
from __future__ import annotations

import os


def configure_threads(torch_threads: int | None = None) -> None:
    """Call before the first render. Respects settings the user made."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")    # effective only before libgomp loads
    os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")
    try:
        import numba
        import numba.np.ufunc.parallel as par

        if not par._is_initialized and numba.config.THREADING_LAYER == "default":
            numba.config.THREADING_LAYER = os.environ["NUMBA_THREADING_LAYER"]
    except Exception:   # numba missing or its internals moved: keep its defaults
        pass
    import torch

    n = torch_threads if torch_threads is not None else int(os.environ.get("GSMAP_TORCH_THREADS", "1"))
    torch.set_num_threads(max(1, n))
