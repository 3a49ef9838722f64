"""Fixtures of tiny synthetic maps (helpers live in mapfixtures.py)."""
from __future__ import annotations

from pathlib import Path

import pytest

from mapfixtures import make_map


@pytest.fixture
def tiny_map(tmp_path) -> Path:
    return make_map(tmp_path / "map")


@pytest.fixture(autouse=True)
def _no_scene_evaluators(monkeypatch):
    """The synthetic nodes here carry made-up MLP weights: keep gsmap.scene's
    deformation evaluators (registered globally on import) out of these tests."""
    from gsmap.io import map_store

    monkeypatch.setattr(map_store, "_EVALUATORS", {"__tried_scene__": True})
