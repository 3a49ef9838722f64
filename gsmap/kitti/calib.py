"""KITTI calibration files (raw, tracking, odometry) -> one `CameraCalib`.

The calibration chain is applied here once (design §4); its rotations are
projected onto SO(3) (KITTI prints 7 digits), which moves them by ~1e-7. Decomposition of a
rectified projection matrix: P_rect_0x = K [I | t] with t = K^-1 P[:, 3], so
T_camx_rect0 is a pure translation by t. KITTI's devkit keeps only
t_x = P[0,3] / P[0,0]; the full K^-1 form makes K @ T_camx_rect0 reproduce P
exactly (for P_rect_02 of 2011_09_26 the two differ by 2.3 mm in x and 2.7 mm
in z), so LiDAR projected with our poses lands where P_rect_02 puts it.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import make_T
from gsmap.kitti.text import as_rotation, parse_numbers, read_text


@dataclass(frozen=True)
class CameraCalib:
    """Calibration of one rectified camera of a KITTI rig."""

    K: np.ndarray                     # [3,3]
    T_cam_rect0: np.ndarray           # [4,4] rectified camera 0 -> this camera (translation only)
    T_cam_velo: np.ndarray | None     # [4,4] Velodyne -> this camera
    T_velo_imu: np.ndarray | None     # [4,4] IMU/GNSS -> Velodyne
    source: Path                      # the (main) calib file


def camera_index(camera: str) -> int:
    """'image_02' | 'image_2' | 'image_0' -> 2 | 2 | 0."""
    m = re.fullmatch(r"image_0?([0-3])", camera)
    if not m:
        raise InputError(f"unknown camera {camera!r} (expected image_00..image_03 or image_0..image_3)")
    return int(m.group(1))


def parse_calib_text(text: str, path: str | Path) -> dict[str, list[str]]:
    """'key: v1 v2 ...' (raw, odometry) or 'key v1 v2 ...' (tracking) lines -> tokens by key.

    Values stay strings: some keys (calib_time) are not numeric and are only
    parsed when a reader asks for them (`calib_matrix`).
    """
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        s = line.strip()
        if not s:
            continue
        head, sep, rest = s.partition(":")
        if sep and " " not in head and "\t" not in head:
            key, toks = head, rest.split()
        else:
            toks = s.split()
            key, toks = toks[0], toks[1:]
        out[key] = toks
    if not out:
        raise InputError("empty calibration file", path)
    return out


def calib_matrix(calib: dict[str, list[str]], keys: str | tuple[str, ...], shape: tuple[int, ...],
                 path: str | Path) -> np.ndarray:
    """The finite matrix under the first present key of `keys`."""
    keys = (keys,) if isinstance(keys, str) else keys
    for k in keys:
        if k in calib:
            n = int(np.prod(shape))
            toks = calib[k]
            if len(toks) != n:
                raise InputError(f"calibration key {k!r}: expected {n} values, got {len(toks)}", path)
            return parse_numbers(toks, path, f"calibration key {k!r}").reshape(shape)
    names = " or ".join(repr(k) for k in keys)
    raise InputError(f"missing calibration key {names}", path)


def camera_from_P(P: np.ndarray, path: str | Path, key: str) -> tuple[np.ndarray, np.ndarray]:
    """Rectified projection [3,4] -> (K [3,3], T_cam_rect0 [4,4])."""
    K = P[:, :3].copy()
    ok = (K[0, 0] > 0 and K[1, 1] > 0 and abs(K[1, 0]) < 1e-9 and np.allclose(K[2], [0, 0, 1], atol=1e-6)
          and 0 < abs(K[0, 0]) < 1e7 and abs(K[1, 1]) < 1e7 and np.all(np.abs(P) < 1e9))
    if not ok:
        raise InputError(f"calibration key {key!r} is not a rectified projection matrix "
                         "(need fx, fy > 0, last row 0 0 1 0)", path)
    t = np.linalg.solve(K, P[:, 3])
    return K, make_T(np.eye(3), t)


def rigid(R: np.ndarray, t: np.ndarray, path: str | Path, what: str) -> np.ndarray:
    R = as_rotation(R, path, what)
    if np.abs(t).max() > 1e3:
        raise InputError(f"{what}: translation {np.abs(t).max():.3g} m is implausible for a sensor rig", path)
    return make_T(R, t)


def read_calib_file(path: str | Path) -> dict[str, list[str]]:
    return parse_calib_text(read_text(path, "calibration file"), path)


def read_raw_calib(day_dir: str | Path, cam: int) -> CameraCalib:
    """KITTI raw: calib_cam_to_cam.txt, calib_velo_to_cam.txt, calib_imu_to_velo.txt in the day folder."""
    day_dir = Path(day_dir)
    p_c2c = day_dir / "calib_cam_to_cam.txt"
    p_v2c = day_dir / "calib_velo_to_cam.txt"
    p_i2v = day_dir / "calib_imu_to_velo.txt"
    c2c = read_calib_file(p_c2c)
    key = f"P_rect_0{cam}"
    K, T_cam_rect0 = camera_from_P(calib_matrix(c2c, key, (3, 4), p_c2c), p_c2c, key)
    R_rect = as_rotation(calib_matrix(c2c, "R_rect_00", (3, 3), p_c2c), p_c2c, "R_rect_00")
    v2c = read_calib_file(p_v2c)
    T_cam0_velo = rigid(calib_matrix(v2c, "R", (3, 3), p_v2c), calib_matrix(v2c, "T", (3,), p_v2c), p_v2c,
                        "velo->cam R")
    T_cam_velo = T_cam_rect0 @ make_T(R_rect, np.zeros(3)) @ T_cam0_velo
    T_velo_imu = None
    if p_i2v.exists():
        i2v = read_calib_file(p_i2v)
        T_velo_imu = rigid(calib_matrix(i2v, "R", (3, 3), p_i2v), calib_matrix(i2v, "T", (3,), p_i2v), p_i2v,
                           "imu->velo R")
    return CameraCalib(K=K, T_cam_rect0=T_cam_rect0, T_cam_velo=T_cam_velo, T_velo_imu=T_velo_imu, source=p_c2c)


def read_tracking_calib(path: str | Path, cam: int, *, need_imu: bool) -> CameraCalib:
    """KITTI tracking calib/<seq>.txt: P0..P3, R_rect (R0_rect), Tr_velo_cam (Tr_velo_to_cam),
    Tr_imu_velo (Tr_imu_to_velo)."""
    path = Path(path)
    c = read_calib_file(path)
    key = f"P{cam}"
    K, T_cam_rect0 = camera_from_P(calib_matrix(c, key, (3, 4), path), path, key)
    R_rect = as_rotation(calib_matrix(c, ("R_rect", "R0_rect"), (3, 3), path), path, "R_rect")
    Tr = calib_matrix(c, ("Tr_velo_cam", "Tr_velo_to_cam"), (3, 4), path)
    T_cam_velo = T_cam_rect0 @ make_T(R_rect, np.zeros(3)) @ rigid(Tr[:, :3], Tr[:, 3], path, "Tr_velo_cam")
    T_velo_imu = None
    if need_imu or any(k in c for k in ("Tr_imu_velo", "Tr_imu_to_velo")):
        Ti = calib_matrix(c, ("Tr_imu_velo", "Tr_imu_to_velo"), (3, 4), path)
        T_velo_imu = rigid(Ti[:, :3], Ti[:, 3], path, "Tr_imu_velo")
    return CameraCalib(K=K, T_cam_rect0=T_cam_rect0, T_cam_velo=T_cam_velo, T_velo_imu=T_velo_imu, source=path)


def read_odometry_calib(path: str | Path, cam: int, *, need_velo: bool) -> CameraCalib:
    """KITTI odometry calib.txt: P0..P3 and Tr (Velodyne -> rectified camera 0)."""
    path = Path(path)
    c = read_calib_file(path)
    key = f"P{cam}"
    K, T_cam_rect0 = camera_from_P(calib_matrix(c, key, (3, 4), path), path, key)
    T_cam_velo = None
    if need_velo or "Tr" in c:
        Tr = calib_matrix(c, "Tr", (3, 4), path)
        T_cam_velo = T_cam_rect0 @ rigid(Tr[:, :3], Tr[:, 3], path, "Tr")
    return CameraCalib(K=K, T_cam_rect0=T_cam_rect0, T_cam_velo=T_cam_velo, T_velo_imu=None, source=path)
