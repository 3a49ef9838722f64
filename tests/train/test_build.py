"""`gsmap build` end to end on a tiny drive: a valid map, lower loss, resume,
divergence handling, the lock, and `gsmap render`."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from build_fixtures import tiny_config

from gsmap.errors import InputError, LockedError
from gsmap.io.map_store import load_map
from gsmap.train import build_map
from gsmap.train import trainer as trainer_mod
from gsmap.train.checkpoint import latest_checkpoint, load_checkpoint
from gsmap.train.lock import LOCK_NAME, acquire, release


def test_tiny_build_writes_a_valid_map(tiny_map, tiny_drive):
    m = load_map(tiny_map)                         # validates schema + sha256 + tensors
    types = sorted(n.type for n in m.nodes.values())
    assert types == ["background", "rigid", "sky"]
    man = m.manifest
    assert man["init"] == "lidar"
    assert man["source"]["holdout"] == [2, 6]
    assert 2 not in man["source"]["frames_used"] and len(man["trajectory"]) == len(man["source"]["frames_used"])
    metrics = json.loads((tiny_map / "metrics.json").read_text())
    assert metrics["steps"] == 40 and metrics["eval_set"] == "holdout"
    # Learned something: held-out PSNR well above a flat grey image's, depth close to the truth.
    assert metrics["psnr"] > 17.0
    assert metrics["depth_gt_median_rel"] < 0.15
    assert (tiny_map / "config.json").is_file()
    assert sorted(p.name for p in (tiny_map / "previews").iterdir())
    assert not (tiny_map / LOCK_NAME).exists()
    assert not (tiny_map / "checkpoints").exists()       # removed once the map is written


def test_resume_of_a_finished_map_is_a_no_op(tiny_map, tiny_drive):
    before = (tiny_map / "map.json").stat().st_mtime_ns
    build_map(tiny_drive, tiny_map, tiny_config(), resume=True)
    assert (tiny_map / "map.json").stat().st_mtime_ns == before


def test_training_lowers_the_loss(tiny_drive, tmp_path, monkeypatch):
    losses = []
    orig = trainer_mod.total_loss

    def spy(*a, **k):
        out = orig(*a, **k)
        losses.append(float(out[0].detach()))
        return out

    monkeypatch.setattr(trainer_mod, "total_loss", spy)
    build_map(tiny_drive, tmp_path / "M", tiny_config(iters=30, checkpoint_every=0, res_schedule=((0.0, 1),),
                                                      previews=0))
    assert np.mean(losses[-6:]) < 0.8 * np.mean(losses[:6])


def test_existing_map_is_refused_without_overwrite(tiny_map, tiny_drive):
    with pytest.raises(InputError, match="already holds a map"):
        build_map(tiny_drive, tiny_map, tiny_config())


class _Kill(Exception):
    pass


def test_resume_ends_where_an_uninterrupted_build_would(tiny_drive, tmp_path, monkeypatch, tiny_map):
    calls = {"n": 0}
    orig = trainer_mod.total_loss

    def dies_at_30(*a, **k):
        calls["n"] += 1
        if calls["n"] == 31:
            raise _Kill()
        return orig(*a, **k)

    monkeypatch.setattr(trainer_mod, "total_loss", dies_at_30)
    with pytest.raises(_Kill):
        build_map(tiny_drive, tmp_path / "R", tiny_config())
    assert load_checkpoint(latest_checkpoint(tmp_path / "R"))[0]["step"] == 20
    monkeypatch.setattr(trainer_mod, "total_loss", orig)
    calls["n"] = 0
    build_map(tiny_drive, tmp_path / "R", tiny_config(), resume=True)
    a = json.loads((tiny_map / "metrics.json").read_text())
    b = json.loads((tmp_path / "R" / "metrics.json").read_text())
    assert b["steps"] == a["steps"] == 40
    assert b["gaussians"] == a["gaussians"]                 # same densification decisions
    assert abs(b["psnr"] - a["psnr"]) < 0.5
    ma, mb = load_map(tiny_map), load_map(tmp_path / "R")
    for name, na in ma.nodes.items():
        assert mb.nodes[name].num_gaussians == na.num_gaussians


def test_resume_refuses_changed_settings(tiny_drive, tiny_map):
    with pytest.raises(InputError, match="different settings"):
        build_map(tiny_drive, tiny_map, tiny_config(lambda_depth=0.5), resume=True)


def test_nan_stops_the_build_and_keeps_the_last_good_checkpoint(tiny_drive, tmp_path, monkeypatch):
    calls = {"n": 0}
    orig = trainer_mod.total_loss

    def nan_after_25(*a, **k):
        calls["n"] += 1
        loss, terms = orig(*a, **k)
        return (loss * float("nan") if calls["n"] > 25 else loss), terms

    monkeypatch.setattr(trainer_mod, "total_loss", nan_after_25)
    with pytest.raises(trainer_mod.TrainingDiverged, match=r"step 25.*last good checkpoint \(step 20\)"):
        build_map(tiny_drive, tmp_path / "N", tiny_config())
    doc, tens = load_checkpoint(latest_checkpoint(tmp_path / "N"))
    assert doc["step"] == 20
    assert all(bool(torch.isfinite(v).all()) for v in tens.values() if v.is_floating_point())
    assert not (tmp_path / "N" / "map.json").exists()
    assert not (tmp_path / "N" / LOCK_NAME).exists()


def test_lock_refuses_a_second_build_and_replaces_a_stale_one(tiny_drive, tmp_path):
    d = tmp_path / "L"
    d.mkdir()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (d / LOCK_NAME).write_text(f"{live.pid}\n")
        with pytest.raises(LockedError, match=f"pid {live.pid}"):
            build_map(tiny_drive, d, tiny_config())
    finally:
        live.kill()
        live.wait()
    # Now that pid is dead: the lock is stale and is taken over.
    p = acquire(d)
    assert int(p.read_text()) == os.getpid()
    release(p)
    assert not p.exists()


def test_render_outputs(tiny_map, tmp_path):
    from gsmap.io.exr import read_depth_exr
    from gsmap.io.images import read_rgb
    from gsmap.scene.views import render_views

    files = render_views(tiny_map, tmp_path / "f2.png", frame=2)
    names = sorted(p.name for p in files)
    assert names == ["f2.png", "f2_alpha.png", "f2_depth.exr", "f2_depth.png"]
    rgb = read_rgb(tmp_path / "f2.png")
    assert rgb.shape == (32, 80, 3)
    depth = read_depth_exr(tmp_path / "f2_depth.exr")
    fin = np.isfinite(depth)
    assert fin.mean() > 0.3 and np.isinf(depth).any()     # ground and walls, and the sky is empty
    # Static render: no car, so the pixels where the car was change.
    stat = render_views(tiny_map, tmp_path / "s2.png", frame=2, static=True)
    assert read_rgb(stat[0]).shape == rgb.shape and not np.allclose(read_rgb(stat[0]), rgb)
    # A pose file, and a short fly-along.
    T = np.asarray(load_map(tiny_map).manifest["trajectory"][0])
    (tmp_path / "pose.txt").write_text(" ".join(f"{x:.9f}" for x in T[:3].reshape(-1)))
    assert render_views(tiny_map, tmp_path / "p.png", pose=tmp_path / "pose.txt")[0].is_file()
    path = render_views(tiny_map, tmp_path / "fly", path=3)
    assert len(path) == 3 and all(p.is_file() for p in path)
    with pytest.raises(InputError, match="expected 12"):
        (tmp_path / "bad.txt").write_text("1 2 3")
        render_views(tiny_map, tmp_path / "b.png", pose=tmp_path / "bad.txt")


def test_from_map_renders_like_the_trained_graph(tiny_map, tiny_drive):
    from gsmap.io.map_store import load_gaussians
    from gsmap.scene.graph import SceneGraph

    m = load_map(tiny_map)
    g = SceneGraph.from_map(m)
    K = np.asarray(m.manifest["camera"]["K"])
    T = np.asarray(m.manifest["trajectory"][1])
    with torch.no_grad():
        r = g.render(T, K, 80, 32, t=float(m.manifest["source"]["frames_used"][1]))
    assert r.alpha.mean() > 0.3
    # The map store's own composition (used by anchors/locate) places the car where the graph does.
    gs = load_gaussians(m, frame=1, static=False)
    rigid = next(n for n in g.dynamic if n.kind == "rigid")
    w = rigid.world(1.0).means.detach()
    assert any(torch.allclose(gs["means"][i:i + len(w)], w, atol=1e-4) for i in range(0, len(gs["means"]) - len(w) + 1, len(w))) \
        or bool(torch.isclose(gs["means"][-len(w):], w, atol=1e-4).all())


def test_cli_bad_drive_is_exit_2_and_creates_nothing(tmp_path, capsys):
    from gsmap_cli.common import run_guarded
    from gsmap_cli.main import cli

    rc = run_guarded(cli, ["build", str(tmp_path / "no_such_drive"), "-o", str(tmp_path / "M"), "--quiet"])
    assert rc == 2
    assert "no_such_drive" in capsys.readouterr().err
    assert not (tmp_path / "M").exists()


def test_cli_render(tiny_map, tmp_path, capsys):
    from gsmap_cli.common import run_guarded
    from gsmap_cli.main import cli

    rc = run_guarded(cli, ["render", str(tiny_map), "--frame", "6", "--static", "-o", str(tmp_path / "r.png"), "--quiet"])
    assert rc == 0 and (tmp_path / "r_depth.exr").is_file()
    rc = run_guarded(cli, ["render", str(tiny_map), "--frame", "99", "-o", str(tmp_path / "x.png"), "--quiet"])
    assert rc == 2 and "outside the map's frames" in capsys.readouterr().err
