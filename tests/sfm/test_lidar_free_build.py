"""`gsmap build` on a drive without LiDAR: the background starts from points
triangulated on the fly, the depth term is off, and the map says which init it used."""
from dataclasses import replace

import json


def test_build_without_lidar_initialises_from_triangulation(tiny_drive, tmp_path):
    from gsmap.train import PRESETS, build_map

    no_lidar = replace(tiny_drive, frames=[replace(f, lidar_path=None, T_world_lidar=None) for f in tiny_drive.frames])
    assert not no_lidar.has_lidar
    cfg = PRESETS["fast"].replace(iters=20, holdout=0, scale=1.0, res_schedule=((0.0, 1),), densify_start=1000,
                                  checkpoint_every=1000, n_near=200, n_far=100, sky_resolution=8,
                                  max_init_points=5000, rigid_nodes=False, deformable_nodes=False)
    from gsmap.train import trainer as trainer_mod

    used = []
    real = trainer_mod._depth_prior

    def spy(map_dir, points):
        out = real(map_dir, points)
        used.append(0 if out is None else len(out))
        return out

    trainer_mod._depth_prior = spy
    try:
        map_dir = build_map(no_lidar, tmp_path / "MAP", cfg)
    finally:
        trainer_mod._depth_prior = real
    assert used and used[0] > 0           # the triangulated + road-prior points supervise depth
    manifest = json.loads((map_dir / "map.json").read_text())
    assert manifest["init"] == "triangulated"
    bg = next(n for n in manifest["nodes"] if n["type"] == "background")
    assert bg["num_gaussians"] > 0
    metrics = json.loads((map_dir / "metrics.json").read_text()) if (map_dir / "metrics.json").is_file() else manifest["metrics"]
    assert metrics["depth_lidar_median_rel"] is None        # no LiDAR: no LiDAR depth term or metric


def test_lidar_free_init_adds_the_dense_stereo_points_to_the_depth_prior(tiny_drive, tmp_path, monkeypatch):
    import numpy as np

    from gsmap.sfm import mvs
    from gsmap.train import PRESETS, build_map
    from gsmap.train import trainer as trainer_mod

    no_lidar = replace(tiny_drive, frames=[replace(f, lidar_path=None, T_world_lidar=None) for f in tiny_drive.frames])
    planted = np.array([[0.5, 0.2, 6.0], [0.7, 0.1, 7.0]])   # stand-ins for the stereo result, easy to find
    calls = []

    def fake_stereo(drive, frame_ids, images, cfg, **kw):
        calls.append((sorted(frame_ids), cfg.max_points))
        return planted, np.full((2, 3), 0.5), {"points": 2, "frames": len(frame_ids)}

    monkeypatch.setattr(mvs, "dense_stereo_points", fake_stereo)
    priors = []
    real = trainer_mod._depth_prior
    monkeypatch.setattr(trainer_mod, "_depth_prior", lambda d, p: priors.append(p) or real(d, p))
    cfg = PRESETS["fast"].replace(iters=2, holdout=0, scale=1.0, res_schedule=((0.0, 1),), densify_start=1000,
                                  checkpoint_every=1000, n_near=50, n_far=20, sky_resolution=8, n_dense=1234,
                                  max_init_points=5000, rigid_nodes=False, deformable_nodes=False)
    build_map(no_lidar, tmp_path / "MAP", cfg)
    assert calls and calls[0][1] == 1234 and len(calls[0][0]) == len(no_lidar.frames)
    prior = priors[0]
    assert all(np.isclose(prior, p).all(1).any() for p in planted)   # both planted points supervise depth
    calls.clear()
    build_map(no_lidar, tmp_path / "MAP0", cfg.replace(n_dense=0))
    assert not calls                                                  # n_dense = 0: no stereo


def test_cli_no_dense_stereo_turns_the_stereo_points_off(tmp_path, monkeypatch):
    import json as _json

    from click.testing import CliRunner

    import gsmap.train
    from gsmap_cli.cmd_build import build_cmd

    seen = []

    def fake_build(drive, map_dir, cfg, **kw):
        seen.append(cfg)
        (tmp_path / "M").mkdir(exist_ok=True)
        (tmp_path / "M" / "metrics.json").write_text(_json.dumps({"psnr": 1.0}))
        return tmp_path / "M"

    monkeypatch.setattr(gsmap.train, "build_map", fake_build)
    for extra, want in (([], 60_000), (["--no-dense-stereo"], 0)):
        r = CliRunner().invoke(build_cmd, [str(tmp_path), "-o", str(tmp_path / "M"), *extra])
        assert r.exit_code == 0, r.output
        assert seen[-1].n_dense == want
