"""Shared test fixtures: paths to the real KITTI fixtures (read in place)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = (ROOT / ".." / "shared" / "data").resolve()
os.environ.setdefault("GSMAP_NO_PROGRESS", "1")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real KITTI fixtures not found at {SHARED_DATA}")
    return SHARED_DATA
