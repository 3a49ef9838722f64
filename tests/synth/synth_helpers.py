"""Helpers of the synth tests: reading the written files the KITTI devkit way."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def read_kv(path: Path) -> dict[str, np.ndarray]:
    """A KITTI calib file: 'key: numbers' per line (lines that are not numbers skipped)."""
    out = {}
    for line in Path(path).read_text().splitlines():
        key, _, val = line.partition(":")
        try:
            out[key] = np.array([float(x) for x in val.split()])
        except ValueError:
            continue
    return out


def calib_chain(day: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """(K, T_cam2_velo, T_velo_imu, width, height) from the written calib files,
    by the KITTI devkit chain P_rect_02 @ R_rect_00 @ T_cam0_velo."""
    cc = read_kv(day / "calib_cam_to_cam.txt")
    vc = read_kv(day / "calib_velo_to_cam.txt")
    iv = read_kv(day / "calib_imu_to_velo.txt")
    P2 = cc["P_rect_02"].reshape(3, 4)
    K = P2[:, :3]
    T_cam2_rect0 = np.eye(4)
    T_cam2_rect0[:3, 3] = np.linalg.solve(K, P2[:, 3])
    R0 = np.eye(4)
    R0[:3, :3] = cc["R_rect_00"].reshape(3, 3)
    Tv = np.eye(4)
    Tv[:3, :3], Tv[:3, 3] = vc["R"].reshape(3, 3), vc["T"]
    Ti = np.eye(4)
    Ti[:3, :3], Ti[:3, 3] = iv["R"].reshape(3, 3), iv["T"]
    W, H = (int(x) for x in cc["S_rect_02"])
    return K, T_cam2_rect0 @ R0 @ Tv, Ti, W, H


def read_poses(path: Path) -> np.ndarray:
    rows = np.loadtxt(path, ndmin=2).reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3] = rows
    return T
