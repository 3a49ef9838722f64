"""Training: losses, densification, the trainer (= `gsmap build`), image metrics."""
import os

# Before torch/numba load their thread pools (see gsmap.train.threads).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")

from gsmap.train.config import PRESETS, BuildConfig  # noqa: E402


def build_map(*args, **kwargs):
    """See gsmap.train.trainer.build_map."""
    from gsmap.train.trainer import build_map as _b

    return _b(*args, **kwargs)


__all__ = ["PRESETS", "BuildConfig", "build_map"]
