"""Concurrency (issue 8), as separate processes: several `gsmap locate` on one
map at once read it only and agree with a single run; a second `gsmap build` or
`gsmap bake-anchors` on an output that a live process holds is refused with one
line (the holder is SIGSTOPped while it holds the lock, so the race cannot be
lost on a slow machine), and once that holder is SIGKILLed its stale lock is taken over.
(The in-process lock logic is in tests/train/test_build.py and tests/anchors/test_lock.py.)"""
from __future__ import annotations

import json
import shutil
import signal
import subprocess
import time

import numpy as np

from reliability_fixtures import BUILD_ARGS, ENV, gsmap, gsmap_argv, render_corridor, snapshot

from gsmap.geometry import make_T, pose_error


def _answer(res: dict) -> dict:
    """What a locate result says, without its timings."""
    return {k: res[k] for k in ("status", "reason", "inliers", "num_iterations") if k in res} | {
        "retrieved": [r.get("name", r) if isinstance(r, dict) else r for r in res.get("retrieved", [])]}


def test_concurrent_locates_read_only_and_agree(corridor_map, tmp_path):
    from gsmap.io.images import write_rgb

    T_gt = make_T(np.eye(3), [0.0, 0.0, 8.0])
    q = write_rgb(tmp_path / "q.png", render_corridor(corridor_map, T_gt))
    before = snapshot(corridor_map)
    single = gsmap("locate", corridor_map, q)
    assert single.returncode == 0, single.stderr
    ref = json.loads(single.stdout)
    procs = [subprocess.Popen(gsmap_argv("locate", corridor_map, q), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=ENV) for _ in range(4)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
        res = json.loads(out)
        assert _answer(res) == _answer(ref)
        dt, _ = pose_error(np.array(res["T_world_cam"]), np.array(ref["T_world_cam"]))
        assert dt < 1e-3                                     # the same pose (RANSAC is seeded)
        assert pose_error(np.array(res["T_world_cam"]), T_gt)[0] < 0.05
    assert snapshot(corridor_map) == before                  # nothing written, touched or left in the map


def _wait_for(pred, proc, timeout=120.0):
    t0 = time.perf_counter()
    while not pred():
        assert proc.poll() is None, "the first process ended before it took the lock"
        assert time.perf_counter() - t0 < timeout
        time.sleep(0.01)


def test_second_build_refused_then_stale_lock_taken_over(town_drive, tmp_path):
    from gsmap.train.lock import LOCK_NAME

    out = tmp_path / "MAP"
    first = subprocess.Popen(gsmap_argv("build", town_drive, "-o", out, *BUILD_ARGS, "--quiet"),
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    try:
        _wait_for(lambda: (out / LOCK_NAME).is_file() and (out / LOCK_NAME).read_text().strip() == str(first.pid),
                  first)
        first.send_signal(signal.SIGSTOP)           # alive, holding the lock, for as long as the second one needs
        second = gsmap("build", town_drive, "-o", out, *BUILD_ARGS, "--resume")
        assert second.returncode == 2, second.stderr
        assert second.stderr.strip().splitlines() == [
            f"error: {out}: another build (pid {first.pid}) is writing this map (wait for it to finish, "
            f"or remove {LOCK_NAME} if that process is not gsmap)"]
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    assert (out / LOCK_NAME).is_file()                      # left behind by the killed build: stale
    third = gsmap("build", town_drive, "-o", out, *BUILD_ARGS, "--resume")
    assert third.returncode == 0, third.stderr
    assert not (out / LOCK_NAME).exists() and (out / "map.json").is_file()


def test_second_bake_refused_then_stale_lock_taken_over(town_map, tmp_path):
    from gsmap.anchors.store import AnchorLibrary

    m = tmp_path / "MAP"
    shutil.copytree(town_map.map_dir, m, ignore=shutil.ignore_patterns("anchors"))
    lock = m / "anchors" / ".lock"
    first = subprocess.Popen(gsmap_argv("bake-anchors", m, "--quiet"), stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, env=ENV)
    try:
        _wait_for(lambda: lock.is_file() and f'"pid": {first.pid}' in lock.read_text(), first)
        first.send_signal(signal.SIGSTOP)
        second = gsmap("bake-anchors", m)
        assert second.returncode == 2, second.stderr
        lines = second.stderr.strip().splitlines()
        assert len(lines) == 1 and str(lock) in lines[0]
        assert f"another bake holds the lock (pid {first.pid})" in lines[0]
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    assert lock.is_file()
    third = gsmap("bake-anchors", m, "--quiet")
    assert third.returncode == 0, third.stderr
    assert not lock.exists() and AnchorLibrary.load(m).verify_all() > 0
