"""Fixtures of the build tests: one tiny drive and one tiny finished build per session."""
import pytest

from build_fixtures import make_tiny_drive, tiny_config


@pytest.fixture(scope="session")
def tiny_drive(tmp_path_factory):
    return make_tiny_drive(tmp_path_factory.mktemp("drive") / "tiny")


@pytest.fixture(scope="session")
def tiny_map(tiny_drive, tmp_path_factory):
    from gsmap.train import build_map

    return build_map(tiny_drive, tmp_path_factory.mktemp("maps") / "MAP", tiny_config())
