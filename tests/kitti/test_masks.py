"""Dynamic masks: projected box silhouettes against brute-force ray casting; files on disk; CLI."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from gsmap.geometry import invert_T, make_T, so3_exp
from gsmap.io.images import read_mask
from gsmap.kitti import read_drive
from gsmap.kitti.masks import NEAR, box_mask, dynamic_mask, write_dynamic_masks

import kitti_writer as kw

W, H = 320, 120
K = np.array([[240.0, 0, 158.3], [0, 240.0, 61.7], [0, 0, 1]])


def raycast_box(T_cam_obj: np.ndarray, lwh) -> np.ndarray:
    """bool [H,W]: the ray through each pixel centre hits the box at depth >= NEAR (slab test)."""
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # z = 1: t is depth
    T_obj_cam = invert_T(T_cam_obj)
    o = T_obj_cam[:3, 3]
    dd = d @ T_obj_cam[:3, :3].T
    half = np.array(lwh) / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - o) / dd, (half - o) / dd
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    return tmax >= np.maximum(tmin, NEAR)


CASES = {
    "ahead": make_T(so3_exp(np.array([0, 0.6, 0])) @ np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0.0]]), [1.5, 0.9, 9.0]),
    "close_left_partly_behind": make_T(np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0.0]]), [-2.2, 0.8, 0.5]),
    "crossing_ahead": make_T(np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]), [0.0, 1.0, 4.0]),
    "camera_inside": make_T(np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0.0]]), [0.2, 0.1, 0.3]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_box_mask_matches_ray_casting(case):
    T, lwh = CASES[case], (4.2, 1.8, 1.5)
    got, want = box_mask(K, T, lwh, W, H), raycast_box(T, lwh)
    assert want.sum() > 50
    assert not (want & ~got).any()        # every pixel that sees the box is masked
    iou = (got & want).sum() / (got | want).sum()
    assert iou > 0.95, iou
    # the (conservative) extra pixels lie only on the silhouette's border
    edge = cv2.dilate(want.astype(np.uint8), np.ones((3, 3))) != cv2.erode(want.astype(np.uint8), np.ones((3, 3)))
    assert not ((got != want) & ~edge).any()


def test_box_behind_camera_gives_empty_mask():
    T = make_T(np.eye(3), [0.0, 0.0, -6.0])
    assert not box_mask(K, T, (4.0, 1.8, 1.5), W, H).any()
    assert not raycast_box(T, (4.0, 1.8, 1.5)).any()


def test_write_dynamic_masks_next_to_images_and_cli(tmp_path, capsys):
    t = kw.make_raw_drive(tmp_path, n=4)
    d = read_drive(t.drive)
    paths = write_dynamic_masks(d, dilate_px=0)
    assert paths == [t.drive / "dynamic_mask_02" / "data" / f"{i:010d}.png" for i in range(4)]
    assert not list((t.drive / "dynamic_mask_02" / "data").glob(".*"))    # no temp files left behind
    d2 = read_drive(t.drive)
    assert all(f.dynamic_mask_path is not None for f in d2.frames)
    for f in d2.frames:
        m = read_mask(f.dynamic_mask_path)
        assert m.shape == (kw.H, kw.W)
        np.testing.assert_array_equal(m, dynamic_mask(d, d.frames[f.index], dilate_px=0))
        raw = cv2.imread(str(f.dynamic_mask_path), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint8 and set(np.unique(raw)) <= {0, 255}
    # frame 2 has only the parked car: its mask is the car's projection
    car = next(i for i in d.instances if i.label == "Car")
    T_cam_car = invert_T(d.frames[2].T_world_cam) @ car.T_world_obj[2]
    c = T_cam_car[:3, 3]
    u, v = (d.K @ c)[:2] / c[2]
    assert read_mask(d2.frames[2].dynamic_mask_path)[int(round(v)), int(round(u))]
    # dilation grows the masks
    assert dynamic_mask(d, d.frames[2], dilate_px=3).sum() > dynamic_mask(d, d.frames[2], dilate_px=0).sum()

    from gsmap_cli.common import run_guarded
    from gsmap_cli.main import cli

    for p in paths:
        p.unlink()
    assert run_guarded(cli, ["masks", str(t.drive), "--dilate-px", "2", "--quiet"]) == 0
    assert "wrote 4 dynamic masks" in capsys.readouterr().out
    assert all(p.is_file() for p in paths)


def test_masks_cli_refuses_a_drive_without_tracklets(tmp_path, capsys):
    from gsmap_cli.common import run_guarded
    from gsmap_cli.main import cli

    t = kw.make_raw_drive(tmp_path, n=2, tracklets=False)
    assert run_guarded(cli, ["masks", str(t.drive), "--quiet"]) == 2
    assert "no tracklets" in capsys.readouterr().err
    assert not (t.drive / "dynamic_mask_02").exists()
    # the library still writes (empty) masks when asked directly
    paths = write_dynamic_masks(read_drive(t.drive))
    assert len(paths) == 2 and not any(read_mask(p).any() for p in paths)
