"""Fixtures of the reliability tests: a tiny synthetic town drive, and its map and
anchors made by uninterrupted `gsmap build` / `gsmap bake-anchors` subprocesses
(the reference the killed runs are compared with, and the map the locate tests use)."""
from __future__ import annotations

import time
from pathlib import Path

import pytest

from reliability_fixtures import BUILD_ARGS, TownMap, corridor, gsmap, synth_drive


@pytest.fixture(scope="session")
def town_drive(tmp_path_factory) -> Path:
    return synth_drive(tmp_path_factory.mktemp("town") / "day", "town")


@pytest.fixture(scope="session")
def town_map(town_drive, tmp_path_factory) -> TownMap:
    map_dir = tmp_path_factory.mktemp("townmap") / "MAP"
    t0 = time.perf_counter()
    p = gsmap("build", town_drive, "-o", map_dir, *BUILD_ARGS, "--quiet")
    assert p.returncode == 0, p.stderr
    t1 = time.perf_counter()
    p = gsmap("bake-anchors", map_dir, "--quiet")
    assert p.returncode == 0, p.stderr
    return TownMap(town_drive, map_dir, t1 - t0, time.perf_counter() - t1)


@pytest.fixture(scope="session")
def corridor_map(tmp_path_factory) -> Path:
    """The anchor tests' textured corridor with baked anchors: queries rendered from it localize to cm."""
    from gsmap.anchors import AnchorConfig, bake_anchors

    map_dir = corridor.make_map(tmp_path_factory.mktemp("corridor") / "MAP", n_frames=16)
    bake_anchors(map_dir, AnchorConfig(spacing=2.0, lateral=(-1.0, 0.0, 1.0), yaw=(0.0,)))
    return map_dir
