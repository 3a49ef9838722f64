"""Fixtures of the anchor tests (helpers in anchor_fixtures.py)."""
import pytest

from anchor_fixtures import make_map


@pytest.fixture(scope="session")
def tiny_map(tmp_path_factory):
    return make_map(tmp_path_factory.mktemp("map") / "MAP")
