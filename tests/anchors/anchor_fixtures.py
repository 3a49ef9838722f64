"""A tiny map store for the anchor tests: a textured corridor (two walls and a
road of small Gaussians) with a sky node, driven straight down its middle."""
from __future__ import annotations

import numpy as np
import torch

from gsmap.geometry import make_T

W, H = 160, 64
K = np.array([[80.0, 0.0, 79.5], [0.0, 80.0, 31.5], [0.0, 0.0, 1.0]])


def corridor_gaussians(seed: int = 0, length: float = 40.0, cell_m: float = 1.0):
    rng = np.random.default_rng(seed)
    pts, flat = [], []  # flat: index of the surface normal axis (Gaussians are thin discs)
    step = 0.25
    zs = np.arange(-5.0, length, step)
    ys = np.arange(-3.0, 1.5, step)
    for x in (-3.0, 3.0):  # walls
        zz, yy = np.meshgrid(zs, ys)
        p = np.stack([np.full(zz.size, x), yy.ravel(), zz.ravel()], 1)
        pts.append(p)
        flat.append(np.zeros(len(p), np.int64))
    xs = np.arange(-3.0, 3.0, step)
    zz, xx = np.meshgrid(zs, xs)
    pts.append(np.stack([xx.ravel(), np.full(zz.size, 1.5), zz.ravel()], 1))  # road (y down)
    flat.append(np.ones(zz.size, np.int64))
    P = np.concatenate(pts)
    normal_axis = np.concatenate(flat)
    # blocky random texture: colour per 1 m cell, plus per-Gaussian noise
    cell = np.floor(P / cell_m).astype(np.int64)
    h = (cell[:, 0] * 73856093 ^ cell[:, 1] * 19349663 ^ cell[:, 2] * 83492791) % 9973
    base = np.stack([(h % 7) / 6.0, (h % 11) / 10.0, (h % 5) / 4.0], 1)
    cols = np.clip(0.7 * base + 0.3 * rng.random(P.shape), 0, 1)
    n = len(P)
    sh = torch.zeros(n, 1, 3)
    sh[:, 0] = torch.from_numpy((cols - 0.5) / 0.28209479).float()
    return {
        "means": torch.from_numpy(P).float(),
        "quats": torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1),
        "log_scales": torch.from_numpy(np.log(np.where(np.arange(3)[None] == normal_axis[:, None], 0.005, 0.15))).float(),
        "opacity_logits": torch.full((n,), 4.0),
        "sh": sh,
    }


def make_map(map_dir, n_frames: int = 12, step: float = 1.0, seed: int = 0, cell_m: float = 1.0):
    from gsmap.io.map_store import NodeData, new_manifest, save_map

    traj = [make_T(np.eye(3), [0.0, 0.0, i * step]) for i in range(n_frames)]
    sky = torch.zeros(6, 4, 4, 3)
    sky[..., 2] = 0.9  # blue sky
    sky[..., 1] = 0.6
    nodes = [NodeData("background", "background", corridor_gaussians(seed, cell_m=cell_m)), NodeData("sky", "sky", {"cubemap": sky})]
    manifest = new_manifest(
        source={"path": "/nonexistent/drive", "layout": "raw", "frames_used": list(range(n_frames)), "holdout": []},
        camera={"K": K.tolist(), "width": W, "height": H},
        world_origin={"gnss": None, "frame": "camera_02 at frame 0"}, init="lidar",
        trajectory=[T.tolist() for T in traj], trajectory_frames=list(range(n_frames)),
    )
    save_map(map_dir, manifest, nodes)
    return map_dir




def add_rigid_car(map_dir, frames: int = 12):
    """Re-save a map with a rigid node: a white block 8 m ahead of each frame's camera."""
    from gsmap.io.map_store import NodeData, load_map, save_map

    m = load_map(map_dir)
    g = np.stack(np.meshgrid(np.linspace(-1, 1, 9), np.linspace(-0.7, 0.7, 7), [0.0]), -1).reshape(-1, 3)
    n = len(g)
    sh = torch.zeros(n, 1, 3)
    sh[:, 0] = (1.0 - 0.5) / 0.28209479
    T = np.stack([make_T(np.eye(3), [0.0, 0.5, i + 8.0]) for i in range(frames)])
    car = NodeData("rigid_car_1", "rigid", {
        "means": torch.from_numpy(g).float(), "quats": torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1),
        "log_scales": torch.full((n, 3), float(np.log(0.15))), "opacity_logits": torch.full((n,), 5.0), "sh": sh,
        "frame_indices": torch.arange(frames), "T_world_obj": torch.from_numpy(T),
        "visible": torch.ones(frames, dtype=torch.uint8)}, {"instance_id": 1, "label": "Car", "size": [2.0, 1.4, 1.4]})
    manifest = {k: v for k, v in m.manifest.items() if k not in ("nodes", "schema_version", "gsmap_version")}
    save_map(map_dir, manifest, list(m.nodes.values()) + [car])
    return map_dir
