"""A tiny synthetic drive (6 frames, scale 0.25) and its triangulation, shared by the sfm tests."""
from __future__ import annotations

from pathlib import Path

import pytest

from gsmap.config import resolve

from sfm_fixtures import HELD_OUT


@pytest.fixture(scope="session")
def tiny_day(tmp_path_factory) -> Path:
    from gsmap.synth import PRESETS, synthesize

    cfg = resolve(PRESETS, "town", frames=6, scale=0.25, queries=2, query_traffic_frac=0.0,
                  query_exposure_frac=0.0)
    return synthesize(tmp_path_factory.mktemp("sfm_synth") / "day", cfg, progress=False)


@pytest.fixture(scope="session")
def tiny_drive(tiny_day):
    from gsmap.kitti import read_drive

    return read_drive(tiny_day)


@pytest.fixture(scope="session")
def tiny_points(tiny_drive, tmp_path_factory) -> Path:
    """Triangulation of every frame but HELD_OUT."""
    from gsmap.sfm import TriangulateConfig, triangulate_drive

    keep = [i for i in range(len(tiny_drive.frames)) if i != HELD_OUT]
    return triangulate_drive(tiny_drive.subset(keep), tmp_path_factory.mktemp("sfm_points") / "points",
                             TriangulateConfig())
