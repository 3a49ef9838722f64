import json
import os
import signal
import subprocess
import sys
from dataclasses import dataclass

import numpy as np
import pytest

from gsmap.config import Config, load_config_file, resolve, write_resolved
from gsmap.errors import InputError
from gsmap.io.atomic import atomic_path, atomic_write_json, sha256_file
from gsmap.io.exr import read_depth_exr, write_depth_exr
from gsmap.io.images import read_rgb, write_rgb


@dataclass(frozen=True)
class Demo(Config):
    iters: int = 10
    lr: float = 0.1
    sizes: tuple = (1, 2)


PRESETS = {"fast": Demo(iters=5), "default": Demo()}


def test_resolve_preset_and_overrides():
    cfg = resolve(PRESETS, "fast", lr=0.5, iters=None)
    assert cfg == Demo(iters=5, lr=0.5)
    with pytest.raises(InputError, match="unknown preset 'nope'"):
        resolve(PRESETS, "nope")
    with pytest.raises(InputError, match="unknown Demo option"):
        resolve(PRESETS, "fast", bogus=1)


def test_config_file_round_trip(tmp_path):
    cfg = Demo(iters=3, sizes=(4, 5))
    path = write_resolved(cfg, tmp_path, preset="fast")
    d = json.loads(path.read_text())
    assert d["preset"] == "fast" and d["sizes"] == [4, 5]
    assert load_config_file(Demo, path) == cfg


def test_atomic_write_failure_leaves_nothing(tmp_path):
    target = tmp_path / "a.json"
    atomic_write_json(target, {"x": 1})
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash")
    assert json.loads(target.read_text()) == {"x": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_atomic_write_survives_sigkill_mid_write(tmp_path):
    """A process killed while writing never leaves a half file under the final name."""
    target = tmp_path / "big.bin"
    code = (
        "import sys; from gsmap.io.atomic import atomic_path\n"
        f"with atomic_path({str(target)!r}) as tmp:\n"
        "    f = open(tmp, 'wb')\n"
        "    f.write(b'x' * 1000); f.flush(); print('writing', flush=True)\n"
        "    import time; time.sleep(30)\n"
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
    assert p.stdout.readline().strip() == b"writing"
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert not target.exists()


def test_sha256(tmp_path):
    p = tmp_path / "x"
    p.write_bytes(b"abc")
    assert sha256_file(p) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"


def test_exr_round_trip_with_inf(tmp_path):
    d = np.random.default_rng(0).uniform(1, 80, size=(9, 13)).astype(np.float32)
    d[2, 3] = np.inf
    write_depth_exr(tmp_path / "d.exr", d)
    np.testing.assert_array_equal(read_depth_exr(tmp_path / "d.exr"), d)


def test_exr_refuses_garbage(tmp_path):
    p = tmp_path / "bad.exr"
    p.write_bytes(b"not an exr")
    with pytest.raises(InputError, match="bad.exr"):
        read_depth_exr(p)


def test_image_round_trip_and_formats(tmp_path):
    rgb = np.random.default_rng(1).uniform(size=(6, 8, 3)).astype(np.float32)
    write_rgb(tmp_path / "a.png", rgb)
    back = read_rgb(tmp_path / "a.png")
    assert back.shape == (6, 8, 3) and back.dtype == np.float32
    assert np.abs(back - rgb).max() <= 0.5 / 255 + 1e-6
    import cv2

    cv2.imwrite(str(tmp_path / "g16.png"), np.full((4, 5), 65535, np.uint16))
    g = read_rgb(tmp_path / "g16.png")
    assert g.shape == (4, 5, 3) and np.allclose(g, 1.0)
    cv2.imwrite(str(tmp_path / "rgba.png"), np.zeros((4, 5, 4), np.uint8))
    assert read_rgb(tmp_path / "rgba.png").shape == (4, 5, 3)
    (tmp_path / "t.png").write_bytes(b"\x89PNG\r\n\x1a\n trunc")
    with pytest.raises(InputError, match="t.png"):
        read_rgb(tmp_path / "t.png")


def test_atomic_files_get_normal_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_json(tmp_path / "p.json", {})
    finally:
        os.umask(old)
    assert (tmp_path / "p.json").stat().st_mode & 0o777 == 0o644
