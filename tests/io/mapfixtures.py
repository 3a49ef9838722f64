"""Tiny synthetic maps built through save_map with random tensors (shared by tests/io)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from gsmap.geometry import make_T, so3_exp
from gsmap.io.map_store import NodeData, new_manifest, save_map

K_CAM = [[720.0, 0.0, 310.3], [0.0, 705.0, 181.7], [0.0, 0.0, 1.0]]


def gaussian_tensors(n: int, deg: int, seed: int, spread: float = 5.0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "means": (torch.rand(n, 3, generator=g) - 0.5) * 2 * spread,
        "quats": torch.randn(n, 4, generator=g),
        "log_scales": torch.randn(n, 3, generator=g) * 0.5 - 2.0,
        "opacity_logits": torch.randn(n, generator=g) * 2.0,
        "sh": torch.randn(n, (deg + 1) ** 2, 3, generator=g) * 0.3,
    }


def track(frames: list[int], seed: int) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(seed)
    T = np.stack([make_T(so3_exp(rng.normal(size=3) * 0.5), rng.normal(size=3) * 4.0) for _ in frames])
    vis = np.ones(len(frames), np.uint8)
    vis[len(frames) // 2] = 0  # hidden in one frame
    return {"frame_indices": torch.tensor(frames, dtype=torch.int64), "T_world_obj": torch.from_numpy(T),
            "visible": torch.from_numpy(vis)}


def make_map(root: Path, *, n_bg: int = 200, deg: int = 3, rigid: bool = True, sky: bool = True,
             deformable: bool = True, anchors: bool = True, trajectory: bool = True) -> Path:
    nodes = [NodeData("background", "background", gaussian_tensors(n_bg, deg, 0))]
    if rigid:
        nodes.append(NodeData("rigid_car_3", "rigid", {**gaussian_tensors(50, deg, 1, 1.5), **track(list(range(2, 9)), 1)},
                              {"instance_id": 3, "label": "Car", "size": [4.0, 1.8, 1.5]}))
    if deformable:
        t = {**gaussian_tensors(20, 1, 2, 0.5), **track(list(range(0, 5)), 2),
             "embedding": torch.randn(8), "mlp.0.weight": torch.randn(16, 11), "mlp.0.bias": torch.randn(16)}
        nodes.append(NodeData("deformable_pedestrian_7", "deformable", t,
                              {"instance_id": 7, "label": "Pedestrian", "size": [0.8, 0.6, 1.8],
                               "mlp": {"layers": [11, 16, 7]}}))
    if sky:
        g = torch.Generator().manual_seed(5)
        nodes.append(NodeData("sky", "sky", {"cubemap": torch.rand(6, 8, 8, 3, generator=g)}))
    extra = {}
    frames = list(range(0, 10))
    if trajectory:
        extra["trajectory"] = [make_T(np.eye(3), [0.0, 0.0, 1.0 * f]).tolist() for f in frames]
        extra["trajectory_frames"] = frames
    man = new_manifest(
        source={"path": "/data/drive", "layout": "raw", "frames_used": [f for f in frames if f % 10], "holdout": [0]},
        camera={"K": K_CAM, "width": 64, "height": 48},
        world_origin={"gnss": [49.0, 8.4, 110.0], "frame": "camera_02 of frame 0"},
        init="lidar", config={"preset": "fast"}, metrics={"psnr": 27.5}, **extra)
    save_map(root, man, nodes)
    if anchors:
        rng = np.random.default_rng(3)
        entries = []
        for i in range(3):
            T = make_T(so3_exp(rng.normal(size=3) * 0.2), rng.normal(size=3))
            entries.append({"name": f"a{i:03d}", "T_world_cam": T.tolist(), "K": K_CAM, "width": 64, "height": 48})
        (root / "anchors").mkdir(exist_ok=True)
        (root / "anchors" / "anchors.json").write_text(json.dumps({"schema_version": 1, "anchors": entries,
                                                                   "features": {"xfeat": "features/xfeat.h5"},
                                                                   "index": {"netvlad": {"path": "index/netvlad.faiss"}}}))
    return root



def run_cli(argv: list[str], capsys) -> tuple[int, str]:
    """Run `gsmap ARGV` in-process (as the console script does); returns (exit code, stderr)."""
    from gsmap_cli.common import run_guarded
    from gsmap_cli.main import cli

    capsys.readouterr()
    rc = run_guarded(cli, [str(a) for a in argv])
    return rc, capsys.readouterr().err
