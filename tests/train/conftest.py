"""Fixtures of the build tests: one tiny drive and one tiny finished build per session."""
import pytest

from build_fixtures import make_tiny_drive

from gsmap.train import PRESETS

TINY = dict(iters=40, holdout=4, scale=1.0, res_schedule=((0.0, 2), (0.5, 1)), densify_start=10, densify_every=10,
            checkpoint_every=20, n_near=300, n_far=200, sky_resolution=8, previews=1, max_init_points=3000,
            sh_increase_every=10)


def tiny_config(**kw):
    return PRESETS["fast"].replace(**{**TINY, **kw})


@pytest.fixture(scope="session")
def tiny_drive(tmp_path_factory):
    return make_tiny_drive(tmp_path_factory.mktemp("drive") / "tiny")


@pytest.fixture(scope="session")
def tiny_map(tiny_drive, tmp_path_factory):
    from gsmap.train import build_map

    return build_map(tiny_drive, tmp_path_factory.mktemp("maps") / "MAP", tiny_config())
