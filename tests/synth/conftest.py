"""Tiny synthetic drives shared by the synth tests (written once per session)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gsmap.config import resolve
from gsmap.synth import PRESETS, synthesize

TINY = dict(frames=4, scale=0.25, queries=6, query_traffic_frac=0.5, query_exposure_frac=0.5)


@pytest.fixture(scope="session")
def tiny_cfg():
    return resolve(PRESETS, "town", **TINY)


@pytest.fixture(scope="session")
def tiny_drive(tmp_path_factory, tiny_cfg) -> Path:
    """A 4-frame town drive at scale 0.25 (310 x 94 pixels)."""
    return synthesize(tmp_path_factory.mktemp("synth") / "day", tiny_cfg, progress=False)
