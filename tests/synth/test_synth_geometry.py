"""Round trips through the written files: oxts -> poses, LiDAR -> image depth,
tracklet boxes around their objects' points, queries off the mapping path."""
from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest

from gsmap.geometry import invert_T, pose_error
from gsmap.io.exr import read_depth_exr
from gsmap.synth.generate import generator_poses
from gsmap.synth.oxts import R_from_rpy, oxts_to_T_world_imu

from synth_helpers import calib_chain, read_poses


def _oxts(drive):
    return np.array([np.loadtxt(p) for p in sorted((drive / "oxts/data").glob("*.txt"))])


def _assert_poses_close(A, B):
    for Ta, Tb in zip(A, B):
        dt, dr = pose_error(Ta, Tb)
        assert dt < 1e-3 and np.degrees(dr) < 1e-3, (dt, np.degrees(dr))


def test_oxts_give_generator_poses(tiny_drive, tiny_cfg):
    """The devkit's convertOxtsToPose + the calib chain recover the generator's
    camera poses (and gt/poses.txt) within 1 mm and 0.001 degrees."""
    K, T_cam_velo, T_velo_imu, _, _ = calib_chain(tiny_drive.parent)
    T_cam_imu = T_cam_velo @ T_velo_imu
    T_world_imu = oxts_to_T_world_imu(_oxts(tiny_drive))
    from_oxts = T_cam_imu @ T_world_imu @ invert_T(T_cam_imu)
    gen = generator_poses(tiny_cfg)
    gt = read_poses(tiny_drive / "gt/poses.txt")
    assert len(from_oxts) == len(gen) == len(gt) == tiny_cfg.frames
    _assert_poses_close(from_oxts, gen)
    _assert_poses_close(gt, gen)
    steps = np.linalg.norm(np.diff(gen[:, :3, 3], axis=0), axis=1)
    assert np.all((steps > 0.7) & (steps < 1.4)), "about 1 m per frame"


def test_read_drive_round_trip(tiny_drive, tiny_cfg):
    """The project's KITTI reader sees the same poses, intrinsics and instances."""
    from gsmap.kitti import read_drive

    d = read_drive(tiny_drive)
    K, _, _, W, H = calib_chain(tiny_drive.parent)
    assert d.layout == "raw" and len(d) == tiny_cfg.frames and (d.width, d.height) == (W, H)
    assert np.allclose(d.K, K)
    _assert_poses_close([f.T_world_cam for f in d.frames], generator_poses(tiny_cfg))
    scene = json.loads((tiny_drive / "gt/scene.json").read_text())
    assert len(d.instances) == len(scene["instances"])
    for inst, s in zip(d.instances, scene["instances"]):
        assert inst.label == s["class"] and np.allclose(inst.size, s["size_lwh"])
    # LiDAR points of an object lie in its box (reader's world poses, box centre frame)
    labels_seen = 0
    for f in d.frames:
        pts = d.load_lidar(f)[:, :3].astype(np.float64)
        lab = np.fromfile(tiny_drive / "gt/lidar_instance" / f"{f.name}.bin", np.uint16).astype(int) - 1
        world = pts @ f.T_world_lidar[:3, :3].T + f.T_world_lidar[:3, 3]
        for inst in d.instances:
            sel = lab == inst.id if hasattr(inst, "id") else None
            if f.index not in inst.T_world_obj or not sel.any():
                continue
            loc = (world[sel] - inst.T_world_obj[f.index][:3, 3]) @ inst.T_world_obj[f.index][:3, :3]
            half = np.array(inst.size) / 2 + 0.03
            assert np.all(np.abs(loc) <= half), (inst.id, np.abs(loc).max(0), half)
            labels_seen += 1
    assert labels_seen > 0
    # LiDAR through the reader's calibration lands on the ground-truth depth
    ok = n = 0
    for f in d.frames:
        pts = d.load_lidar(f)[:, :3].astype(np.float64)
        lab = np.fromfile(tiny_drive / "gt/lidar_instance" / f"{f.name}.bin", np.uint16)
        T = invert_T(f.T_world_cam) @ f.T_world_lidar
        p = pts @ T[:3, :3].T + T[:3, 3]
        front = p[:, 2] > 1.0
        p, lab = p[front], lab[front]
        uv = p @ d.K.T
        uv = uv[:, :2] / uv[:, 2:]
        inside = (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
        depth = read_depth_exr(d.gt_dir / "depth" / f"{f.name}.exr")
        z, planar = _bilinear_inverse_depth(depth, uv[inside])
        sel = planar & (lab[inside] == 0)
        n += sel.sum()
        ok += (np.abs(z[sel] - p[inside][sel, 2]) < 0.02).sum()
    assert n > 1000 and ok / n >= 0.99


def _bilinear_inverse_depth(depth, uv):
    H, W = depth.shape
    u0 = np.floor(uv[:, 0]).astype(int)
    v0 = np.floor(uv[:, 1]).astype(int)
    a, b = uv[:, 0] - u0, uv[:, 1] - v0
    inv = 1.0 / depth
    u1, v1 = np.minimum(u0 + 1, W - 1), np.minimum(v0 + 1, H - 1)
    with np.errstate(divide="ignore"):      # sky (inverse depth 0) gives inf, and is not planar below
        z = 1.0 / ((1 - a) * (1 - b) * inv[v0, u0] + a * (1 - b) * inv[v0, u1] + (1 - a) * b * inv[v1, u0]
                   + a * b * inv[v1, u1])
    # planarity of the 4x4 neighbourhood: second differences of inverse depth vanish on a plane,
    # so there the interpolation is exact; elsewhere the point sits on a depth edge
    pad = np.pad(inv, 2, constant_values=0.0)
    win = np.stack([pad[v0 + 2 + dv, u0 + 2 + du] for dv in (-1, 0, 1, 2) for du in (-1, 0, 1, 2)], 1)
    win = win.reshape(-1, 4, 4)
    d2 = np.maximum(np.abs(win[:, :, 2:] - 2 * win[:, :, 1:-1] + win[:, :, :-2]).max((1, 2)),
                    np.abs(win[:, 2:, :] - 2 * win[:, 1:-1, :] + win[:, :-2, :]).max((1, 2)))
    planar = (win > 0).all((1, 2)) & (d2 < 2e-3 * inv[v0, u0])
    return z, planar


def test_lidar_agrees_with_ground_truth_depth(tiny_drive, tiny_cfg):
    """Velodyne points projected with the written calibration land on the
    ground-truth depth: within 2 cm for >= 99% of the points on static surfaces
    (away from depth edges, where a pixel grid cannot say which surface a point is on)."""
    check_lidar_depth(tiny_drive, tiny_cfg.frames)


def check_lidar_depth(tiny_drive, frames: int, testable: float = 0.7) -> None:
    K, T_cam_velo, _, W, H = calib_chain(tiny_drive.parent)
    ok_all = n_all = n_static = 0
    for k in range(frames):
        name = f"{k:010d}"
        pts = np.fromfile(tiny_drive / "velodyne_points/data" / f"{name}.bin", np.float32).reshape(-1, 4)
        lab = np.fromfile(tiny_drive / "gt/lidar_instance" / f"{name}.bin", np.uint16)
        assert len(lab) == len(pts) > 1000
        assert np.all((pts[:, 3] >= 0) & (pts[:, 3] <= 1))
        depth = read_depth_exr(tiny_drive / "gt/depth" / f"{name}.exr")
        inst = cv2.imread(str(tiny_drive / "gt/instance_mask" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        p = pts[:, :3].astype(np.float64) @ T_cam_velo[:3, :3].T + T_cam_velo[:3, 3]
        front = p[:, 2] > 1.0
        p, lab = p[front], lab[front]
        uv = p @ K.T
        uv = uv[:, :2] / uv[:, 2:]
        inside = (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
        p, uv, lab = p[inside], uv[inside], lab[inside]
        r = np.round(uv).astype(int)
        static = (lab == 0) & (inst[r[:, 1], r[:, 0]] == 0)
        z, planar = _bilinear_inverse_depth(depth, uv)
        sel = static & planar
        n_static += static.sum()
        n_all += sel.sum()
        ok_all += (np.abs(z[sel] - p[sel, 2]) < 0.02).sum()
    assert n_all > testable * n_static > 1000, "most static points must be testable"
    assert ok_all / n_all >= 0.99, ok_all / n_all


def _tracklets(drive):
    root = ET.parse(drive / "tracklet_labels.xml").getroot()
    out = []
    for item in root.find("tracklets").findall("item"):
        poses = [{c.tag: float(c.text) for c in p} for p in item.find("poses").findall("item")]
        out.append(dict(type=item.findtext("objectType"), h=float(item.findtext("h")), w=float(item.findtext("w")),
                        l=float(item.findtext("l")), first=int(item.findtext("first_frame")), poses=poses))
    assert int(root.find("tracklets").findtext("count")) == len(out)
    return out


def test_tracklet_boxes_contain_their_points(tiny_drive, tiny_cfg):
    assert {"Car", "Pedestrian"} <= check_tracklets(tiny_drive, tiny_cfg.frames)


def check_tracklets(tiny_drive, frames: int) -> set[str]:
    """Every object's LiDAR points lie in its tracklet box; no static point lies inside a box."""
    trk = _tracklets(tiny_drive)
    scene = json.loads((tiny_drive / "gt/scene.json").read_text())
    assert [t["type"] for t in trk] == [i["class"] for i in scene["instances"]]
    checked = set()
    m = 0.02
    for k in range(frames):
        name = f"{k:010d}"
        pts = np.fromfile(tiny_drive / "velodyne_points/data" / f"{name}.bin", np.float32).reshape(-1, 4)[:, :3]
        lab = np.fromfile(tiny_drive / "gt/lidar_instance" / f"{name}.bin", np.uint16).astype(int) - 1
        static = pts[lab < 0].astype(np.float64)
        for i, t in enumerate(trk):
            j = k - t["first"]
            if not 0 <= j < len(t["poses"]):
                assert not (lab == i).any(), "points of an object at a frame without its tracklet pose"
                continue
            q = t["poses"][j]
            R = R_from_rpy(q["rx"], q["ry"], q["rz"])
            c = np.array([q["tx"], q["ty"], q["tz"]])        # bottom centre
            loc = (pts[lab == i] - c) @ R
            if len(loc):
                assert np.all(np.abs(loc[:, 0]) <= t["l"] / 2 + m) and np.all(np.abs(loc[:, 1]) <= t["w"] / 2 + m)
                assert np.all((loc[:, 2] >= -m) & (loc[:, 2] <= t["h"] + m))
                checked.add(t["type"])
            # nothing static inside an object's box (above the ground it stands on)
            ls = (static - c) @ R
            inside = (np.abs(ls[:, 0]) < t["l"] / 2 - 0.05) & (np.abs(ls[:, 1]) < t["w"] / 2 - 0.05) & \
                     (ls[:, 2] > 0.1) & (ls[:, 2] < t["h"] - 0.05)
            assert not inside.any(), (t['type'], k, ls[inside][:5])
    return checked


@pytest.mark.parametrize("preset", ["boulevard", "highway"])
def test_other_presets(tmp_path, tiny_cfg, preset):
    from gsmap.config import resolve
    from gsmap.synth import PRESETS, synthesize

    cfg = resolve(PRESETS, preset, frames=2, scale=0.25, queries=1)
    drive = synthesize(tmp_path / preset, cfg, progress=False)
    scene = json.loads((drive / "gt/scene.json").read_text())
    moving = [i for i in scene["instances"] if i["moving"]]
    assert len(moving) >= (15 if preset == "highway" else 5)
    assert "Car" in check_tracklets(drive, 2)
    check_lidar_depth(drive, 2, testable=0.5)   # foliage: fewer points away from depth edges
    _assert_poses_close(read_poses(drive / "gt/poses.txt"), generator_poses(cfg))


def test_queries_off_the_path(tiny_drive, tiny_cfg):
    q = json.loads((tiny_drive / "queries/queries.json").read_text())["queries"]
    names = [r["name"] for r in q]
    assert names == sorted(names) and len(names) == tiny_cfg.queries
    T = read_poses(tiny_drive / "queries/poses.txt")
    assert np.allclose(T, np.array([r["T_world_cam"] for r in q]))
    gt = read_poses(tiny_drive / "gt/poses.txt")
    centres = gt[:, :3, 3]
    for r, Tq in zip(q, T):
        img = cv2.imread(str(tiny_drive / "queries" / r["image"]))
        assert img is not None and img.shape[:2] == (94, 310)
        assert abs(r["lateral_offset_m"]) <= 1.5 and abs(r["yaw_offset_deg"]) <= 10.0
        # distance of the camera from the mapping path (segments between frame centres)
        a, b = centres[:-1], centres[1:]
        s = np.clip(np.einsum("ij,ij->i", Tq[:3, 3] - a, b - a) / np.einsum("ij,ij->i", b - a, b - a), 0, 1)
        off = np.min(np.linalg.norm(a + s[:, None] * (b - a) - Tq[:3, 3], axis=1))
        assert off == pytest.approx(abs(r["lateral_offset_m"]), abs=0.3)
        assert 0 <= r["nearest_frame"] < tiny_cfg.frames
    assert max(abs(r["lateral_offset_m"]) for r in q) > 0.5
    assert any(r["variations"]["traffic"] for r in q) and any(r["variations"]["exposure"] for r in q)
