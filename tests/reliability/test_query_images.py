"""Queries that are not what they seem, the cases test_locate_e2e.py leaves out
(issue 8): a huge 8000x8000 PNG is refused from its header (fast, without
decoding 768 MB), and EXIF-rotated JPEGs are read as they are displayed, as
PIL's ImageOps.exif_transpose and hloc (cv2.imread) do: one whose stored pixels
are turned and tagged back upright localizes like the original; one that turns
into a portrait image no longer fits the map's camera and is refused clearly."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, ImageOps

from reliability_fixtures import ENV, corridor, render_corridor as render_query

from gsmap.geometry import make_T, pose_error

# Runs the CLI in-process and reports its own peak RSS: what refusing a query cost.
PEAK_RSS = ("import resource, sys\n"
            "from gsmap_cli.common import run_guarded\n"
            "from gsmap_cli.main import cli\n"
            "rc = run_guarded(cli, sys.argv[1:])\n"
            "print('maxrss_kb', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)\n"
            "sys.exit(rc)\n")


def locate_cli(map_dir, query, script: str | None = None):
    argv = ([sys.executable, "-c", script] if script else [sys.executable, "-m", "gsmap_cli.main"])
    t0 = time.perf_counter()
    p = subprocess.run([*argv, "locate", str(map_dir), str(query)], capture_output=True, text=True, timeout=300,
                       env=ENV)
    return p, time.perf_counter() - t0


def peak_kb(stderr: str) -> int:
    return int(next(line.split()[1] for line in stderr.splitlines() if line.startswith("maxrss_kb")))


def test_huge_png_is_refused_from_its_header(corridor_map, tmp_path):
    huge = tmp_path / "huge.png"
    cv2.imwrite(str(huge), np.zeros((8000, 8000, 3), np.uint8), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((8, 8, 3), np.uint8))       # also refused from the header (too small)
    p_small, _ = locate_cli(corridor_map, small, PEAK_RSS)
    p, dt = locate_cli(corridor_map, huge, PEAK_RSS)
    assert p.returncode == 2, p.stderr
    lines = [x for x in p.stderr.splitlines() if not x.startswith("maxrss_kb")]
    assert len(lines) == 1 and "huge.png" in lines[0] and "8000x8000" in lines[0] and "too large" in lines[0]
    assert "Traceback" not in p.stderr and p.stdout == ""
    # Not decoded: the refusal costs what refusing an 8x8 image costs (decoding alone would be 192 MB of
    # uint8 and 768 MB as float32), and it is quick.
    assert p_small.returncode == 2 and "too small" in p_small.stderr
    extra_mb = (peak_kb(p.stderr) - peak_kb(p_small.stderr)) / 1024
    assert extra_mb < 40, extra_mb
    assert dt < 30, dt


def _jpeg(path: Path, pixels: np.ndarray, orientation: int | None) -> Path:
    im = Image.fromarray(pixels)
    if orientation is None:
        im.save(path, quality=95)
    else:
        ex = Image.Exif()
        ex[0x0112] = orientation
        im.save(path, quality=95, exif=ex.tobytes())
    return path


def test_exif_rotated_jpegs(corridor_map, tmp_path):
    from gsmap.io.images import image_size

    W, H = 2 * corridor.W, 2 * corridor.H       # twice the map's size (K scaled): enough texture for JPEG noise
    plain_poses = {}
    for z in (6.0, 8.0):
        T_gt = make_T(np.eye(3), [0.0, 0.0, z])
        up = render_query(corridor_map, T_gt, scale=2)                     # [128, 320, 3]: what the camera saw
        plain = _jpeg(tmp_path / f"plain{z:g}.jpg", up, None)
        # Stored turned a quarter, tagged so that a viewer shows it upright: 6 = turn 90 deg clockwise to
        # display, 8 = anticlockwise. np.rot90(k=1) turns anticlockwise.
        rot6 = _jpeg(tmp_path / f"rot6_{z:g}.jpg", np.ascontiguousarray(np.rot90(up, 1)), 6)
        rot8 = _jpeg(tmp_path / f"rot8_{z:g}.jpg", np.ascontiguousarray(np.rot90(up, -1)), 8)
        for f in (rot6, rot8):   # the fixture itself: PIL displays them as the upright query
            assert np.asarray(ImageOps.exif_transpose(Image.open(f))).shape == up.shape
            assert image_size(f) == (W, H)
        for f in (plain, rot6, rot8):
            p, _ = locate_cli(corridor_map, f)
            assert p.returncode == 0, (f.name, p.stderr, p.stdout[-800:])
            res = json.loads(p.stdout)
            assert res["image_size"] == [W, H]
            dt, dr = pose_error(np.array(res["T_world_cam"]), T_gt)
            assert dt < 0.05 and np.degrees(dr) < 0.5, (f.name, dt, np.degrees(dr))
            if f is plain:
                plain_poses[z] = np.array(res["T_world_cam"])
            else:                                   # like the original, to JPEG noise
                assert pose_error(np.array(res["T_world_cam"]), plain_poses[z])[0] < 0.02, f.name

        # Upright pixels tagged 6: displayed as a 128x320 portrait, which the map's 160x64 camera is not.
        if z == 6.0:
            wrong = _jpeg(tmp_path / "portrait.jpg", up, 6)
            p, _ = locate_cli(corridor_map, wrong)
            assert p.returncode == 2 and p.stdout == "" and "Traceback" not in p.stderr
            assert len(p.stderr.strip().splitlines()) == 1
            assert "portrait.jpg" in p.stderr and "128x320" in p.stderr and "aspect ratio" in p.stderr
