"""Fixtures of tiny synthetic maps (helpers live in mapfixtures.py)."""
from __future__ import annotations

from pathlib import Path

import pytest

from mapfixtures import make_map


@pytest.fixture
def tiny_map(tmp_path) -> Path:
    return make_map(tmp_path / "map")
