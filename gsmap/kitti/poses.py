"""Trajectory files: KITTI odometry (12 numbers a line, row-major 3x4 T_world_cam)
and TUM (`t tx ty tz qx qy qz qw`, '#' comments)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import invert_T, make_T, quat_to_rotmat
from gsmap.kitti.text import numeric_rows, read_text, rows_to_T

POSE_FORMATS = ("auto", "kitti", "tum")


@dataclass(frozen=True)
class Trajectory:
    T_world_cam: np.ndarray          # [N,4,4] as stored in the file (camera of the file's convention)
    timestamps: np.ndarray | None    # [N] seconds (TUM), None for KITTI
    format: str                      # "kitti" | "tum"
    path: Path


def parse_kitti_poses(text: str, path: str | Path) -> np.ndarray:
    """[N,4,4] from KITTI odometry lines (12 values each)."""
    T = rows_to_T(numeric_rows(text, path, 12, what="poses"), path)
    if np.abs(T[:, :3, 3]).max() > 1e7:
        raise InputError("translation above 1e7 m: not a metric trajectory", path)
    return T


def parse_tum_poses(text: str, path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(timestamps [N], T_world_cam [N,4,4]) from TUM lines."""
    rows = numeric_rows(text, path, 8, comments="#", what="poses")
    q_xyzw = rows[:, 4:8]
    with np.errstate(over="ignore", invalid="ignore"):   # 1e308 components: inf norm, refused below
        n = np.linalg.norm(q_xyzw, axis=1)
    if np.any(~(np.abs(n - 1.0) < 1e-2)):
        i = int(np.argmax(~(np.abs(n - 1.0) < 1e-2)))
        raise InputError(f"line {i + 1}: quaternion norm {n[i]:.4g} is not 1", path)
    if np.any(np.abs(rows[:, 1:4]) > 1e7):
        raise InputError("translation above 1e7 m: not a metric trajectory", path)
    q_wxyz = q_xyzw[:, [3, 0, 1, 2]]
    T = np.stack([make_T(quat_to_rotmat(q), t) for q, t in zip(q_wxyz, rows[:, 1:4])])
    t = rows[:, 0]
    if np.any(np.diff(t) < 0):
        raise InputError(f"timestamps go backwards at line {int(np.argmax(np.diff(t) < 0)) + 2}", path)
    return t, T


def detect_pose_format(text: str, path: str | Path) -> str:
    """'kitti' (12 columns) or 'tum' (8 columns), from the first data line."""
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        n = len(s.split())
        if n == 12:
            return "kitti"
        if n == 8:
            return "tum"
        raise InputError(f"cannot tell the pose format: first line has {n} values "
                         "(KITTI has 12, TUM has 8)", path)
    raise InputError("no poses in file (empty)", path)


def read_trajectory(path: str | Path, fmt: str = "auto") -> Trajectory:
    path = Path(path)
    if fmt not in POSE_FORMATS:
        raise InputError(f"unknown pose format {fmt!r} (use one of {', '.join(POSE_FORMATS)})", path)
    text = read_text(path, "pose file")
    if fmt == "auto":
        fmt = detect_pose_format(text, path)
    if fmt == "kitti":
        return Trajectory(parse_kitti_poses(text, path), None, "kitti", path)
    t, T = parse_tum_poses(text, path)
    return Trajectory(T, t, "tum", path)


def rebase(T_world_cam: np.ndarray) -> np.ndarray:
    """[N,4,4] -> same trajectory with frame 0 at the identity."""
    return invert_T(T_world_cam[0])[None] @ T_world_cam


def cam0_to_cam(T_world_cam0: np.ndarray, T_cam_rect0: np.ndarray) -> np.ndarray:
    """Poses of rectified camera 0 -> poses of camera x, re-based to camera x at frame 0."""
    return rebase(T_world_cam0 @ invert_T(T_cam_rect0)[None])


def format_kitti_poses(T_world_cam: np.ndarray) -> str:
    """[N,4,4] -> KITTI odometry text (12 numbers a line, row-major 3x4)."""
    return "".join(" ".join(f"{x:.12e}" for x in T[:3, :4].reshape(-1)) + "\n" for T in np.asarray(T_world_cam))


def format_tum_poses(timestamps: np.ndarray, T_world_cam: np.ndarray) -> str:
    """[N], [N,4,4] -> TUM text (t tx ty tz qx qy qz qw)."""
    from gsmap.geometry import rotmat_to_quat

    lines = []
    for t, T in zip(timestamps, T_world_cam):
        q = rotmat_to_quat(T[:3, :3])
        vals = [t, *T[:3, 3], q[1], q[2], q[3], q[0]]
        lines.append(" ".join(f"{x:.12f}" for x in vals))
    return "\n".join(lines) + "\n"
