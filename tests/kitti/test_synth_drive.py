"""A drive from `gsmap synth` through the reader: poses equal gt/poses.txt, and the
tracklet box masks cover the ground-truth object pixels."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from gsmap.geometry import pose_error
from gsmap.kitti import read_drive
from gsmap.kitti.masks import dynamic_mask
from gsmap.kitti.poses import read_trajectory


@pytest.fixture(scope="module")
def synth_drive(tmp_path_factory):
    gen = pytest.importorskip("gsmap.synth.generate")
    from gsmap.synth.config import SynthConfig

    out = tmp_path_factory.mktemp("synth") / "day"
    gen.synthesize(out, SynthConfig(frames=4, scale=0.2, seed=3), progress=False)
    return read_drive(out)


def test_synth_drive_reads_with_gt(synth_drive):
    d = synth_drive
    assert d.layout == "raw" and len(d) == 4 and d.gt_dir is not None and d.pose_source == "oxts"
    assert all(f.sky_mask_path and f.dynamic_mask_path and f.lidar_path for f in d.frames)
    gt = read_trajectory(d.gt_dir / "poses.txt").T_world_cam
    for f, T in zip(d.frames, gt):
        dt, dr = pose_error(f.T_world_cam, T)
        assert dt < 1e-3 and np.degrees(dr) < 1e-3
    assert d.instances and d.gnss_origin is not None


def test_box_masks_cover_ground_truth_objects(synth_drive):
    d = synth_drive
    covered = total = 0
    for f in d.frames:
        inst = cv2.imread(str(d.gt_dir / "instance_mask" / f"{f.name}.png"), cv2.IMREAD_UNCHANGED)
        obj = inst > 0
        m = dynamic_mask(d, f, dilate_px=0)
        covered += int((obj & m).sum())
        total += int(obj.sum())
    assert total > 100 and covered / total > 0.99
