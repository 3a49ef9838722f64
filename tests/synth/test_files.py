"""The written drive has the KITTI raw layout with consistent counts and sizes."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from gsmap.errors import InputError
from gsmap.io.exr import read_depth_exr
from gsmap.synth import DRIVE_NAME, synthesize

from synth_helpers import read_kv


def test_layout_and_counts(tiny_drive, tiny_cfg):
    day = tiny_drive.parent
    assert tiny_drive.name == DRIVE_NAME == "2011_09_26_drive_0001_sync"
    for f in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"):
        assert (day / f).is_file()
    n = tiny_cfg.frames
    names = [f"{i:010d}" for i in range(n)]
    for sub, ext in [("image_02/data", "png"), ("velodyne_points/data", "bin"), ("oxts/data", "txt"),
                     ("sky_mask_02/data", "png"), ("dynamic_mask_02/data", "png"), ("gt/depth", "exr"),
                     ("gt/instance_mask", "png"), ("gt/lidar_instance", "bin")]:
        assert sorted(p.stem for p in (tiny_drive / sub).glob(f"*.{ext}")) == names, sub
    for sub in ("image_02", "velodyne_points", "oxts"):
        lines = (tiny_drive / sub / "timestamps.txt").read_text().splitlines()
        assert len(lines) == n and lines[0].startswith("2011-09-26 ")
    assert len((tiny_drive / "oxts/dataformat.txt").read_text().splitlines()) == 30
    for p in (tiny_drive / "oxts/data").glob("*.txt"):
        assert len(p.read_text().split()) == 30
    assert not any(p.name.startswith(".") for p in day.iterdir()), "temporary folder left behind"


def test_image_size_matches_calib(tiny_drive, tiny_cfg):
    cc = read_kv(tiny_drive.parent / "calib_cam_to_cam.txt")
    W, H = (int(x) for x in cc["S_rect_02"])
    assert (W, H) == (round(1242 * tiny_cfg.scale), round(375 * tiny_cfg.scale))
    P2 = cc["P_rect_02"].reshape(3, 4)
    # KITTI 2011_09_26 focal length scaled with the image
    assert P2[0, 0] == pytest.approx(7.215377e2 * W / 1242, rel=1e-9)
    img = cv2.imread(str(tiny_drive / "image_02/data/0000000000.png"), cv2.IMREAD_UNCHANGED)
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    assert img.std() > 20, "image has no texture"
    depth = read_depth_exr(tiny_drive / "gt/depth/0000000000.exr")
    sky = cv2.imread(str(tiny_drive / "sky_mask_02/data/0000000000.png"), cv2.IMREAD_UNCHANGED)
    inst = cv2.imread(str(tiny_drive / "gt/instance_mask/0000000000.png"), cv2.IMREAD_UNCHANGED)
    assert depth.shape == sky.shape == inst.shape == (H, W)
    assert inst.dtype == np.uint16 and set(np.unique(sky)) <= {0, 255}
    assert np.array_equal(sky == 255, np.isinf(depth)), "sky mask must be exactly the pixels without depth"
    assert 0.02 < (sky == 255).mean() < 0.6
    assert np.all(depth[np.isfinite(depth)] > 0)


def test_scene_json_and_masks(tiny_drive, tiny_cfg):
    scene = json.loads((tiny_drive / "gt/scene.json").read_text())
    assert scene["preset"] == "town" and scene["seed"] == tiny_cfg.seed and scene["frames"] == tiny_cfg.frames
    assert scene["generator"]
    inst = scene["instances"]
    assert [i["id"] for i in inst] == list(range(len(inst)))
    assert any(i["moving"] for i in inst) and any(not i["moving"] for i in inst)
    assert {"Car", "Pedestrian"} <= {i["class"] for i in inst}
    moving = {i["id"] for i in inst if i["moving"]}
    cfg = json.loads((tiny_drive / "gt/synth_config.json").read_text())
    assert cfg["frames"] == tiny_cfg.frames and cfg["preset"] == "town"
    # dynamic mask = pixels of moving instances in the instance mask
    for k in range(tiny_cfg.frames):
        im = cv2.imread(str(tiny_drive / f"gt/instance_mask/{k:010d}.png"), cv2.IMREAD_UNCHANGED).astype(int) - 1
        dyn = cv2.imread(str(tiny_drive / f"dynamic_mask_02/data/{k:010d}.png"), cv2.IMREAD_UNCHANGED) == 255
        assert np.array_equal(dyn, np.isin(im, list(moving)))
    assert any((cv2.imread(str(p), cv2.IMREAD_UNCHANGED) == 255).any()
               for p in (tiny_drive / "dynamic_mask_02/data").glob("*.png")), "no moving object seen"


def test_refuses_non_empty_output(tmp_path, tiny_cfg):
    (tmp_path / "x.txt").write_text("mine")
    with pytest.raises(InputError, match="not empty"):
        synthesize(tmp_path, tiny_cfg.replace(frames=1, scale=0.1, queries=1), progress=False)
    drive = synthesize(tmp_path, tiny_cfg.replace(frames=1, scale=0.1, queries=1), overwrite=True, progress=False)
    assert (drive / "image_02/data/0000000000.png").is_file()


def test_bad_config_refused(tmp_path, tiny_cfg):
    with pytest.raises(InputError, match="frames"):
        synthesize(tmp_path / "a", tiny_cfg.replace(frames=0), progress=False)
    with pytest.raises(InputError, match="scale"):
        synthesize(tmp_path / "b", tiny_cfg.replace(scale=0.0), progress=False)
    with pytest.raises(InputError, match="preset"):
        synthesize(tmp_path / "c", tiny_cfg.replace(preset="mars"), progress=False)


def test_resolved_config_reproduces_the_drive(tiny_drive, tiny_cfg):
    """gt/synth_config.json loads back into the same SynthConfig (a drive can be regenerated)."""
    from gsmap.config import load_config_file
    from gsmap.synth import SynthConfig

    cfg = load_config_file(SynthConfig, tiny_drive / "gt/synth_config.json")
    assert cfg.replace(preset=tiny_cfg.preset) == tiny_cfg
