"""Training: losses, densification, the trainer (= `gsmap build`), image metrics."""
from gsmap.train.config import PRESETS, BuildConfig


def build_map(*args, **kwargs):
    """See gsmap.train.trainer.build_map."""
    from gsmap.train.trainer import build_map as _b

    return _b(*args, **kwargs)


__all__ = ["PRESETS", "BuildConfig", "build_map"]
