"""Tiny hand-made KITTI folders (raw, tracking, odometry) with known ground truth.

Calibration is KITTI's 2011_09_26 (P_rect scaled to a 96x32 image); the IMU
moves along a gentle curve. Every folder is written from ground truth chosen
here, so the readers can be checked against it.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from gsmap.geometry import invert_T, make_T, so3_exp
from gsmap.kitti.oxts import T_world_imu_to_oxts, format_oxts_line, mercator_origin
from gsmap.kitti.poses import format_kitti_poses
from gsmap.kitti.tracklets import Tracklet, write_tracklets_xml

W, H = 96, 32
SCALE = W / 1242.0
FX = 721.5377 * SCALE
CX, CY = 609.5593 * SCALE, 172.854 * SCALE
# P_rect_0x of 2011_09_26 scaled; camera 2 keeps the real small y/z terms of P_rect_02
P_RECT = {
    0: np.array([[FX, 0, CX, 0], [0, FX, CY, 0], [0, 0, 1, 0]]),
    1: np.array([[FX, 0, CX, -387.5744 * SCALE], [0, FX, CY, 0], [0, 0, 1, 0]]),
    2: np.array([[FX, 0, CX, 44.85728 * SCALE], [0, FX, CY, 0.2163791 * SCALE], [0, 0, 1, 0.002745884]]),
    3: np.array([[FX, 0, CX, -339.5242 * SCALE], [0, FX, CY, 2.199936 * SCALE], [0, 0, 1, 0.002729905]]),
}
R_RECT_00 = np.array([[9.999239e-01, 9.837760e-03, -7.445048e-03], [-9.869795e-03, 9.999421e-01, -4.278459e-03],
                      [7.402527e-03, 4.351614e-03, 9.999631e-01]])
R_VELO_CAM = np.array([[7.533745e-03, -9.999714e-01, -6.166020e-04], [1.480249e-02, 7.280733e-04, -9.998902e-01],
                       [9.998621e-01, 7.523790e-03, 1.480755e-02]])
T_VELO_CAM = np.array([-4.069766e-03, -7.631618e-02, -2.717806e-01])
R_IMU_VELO = np.array([[9.999976e-01, 7.553071e-04, -2.035826e-03], [-7.854027e-04, 9.998898e-01, -1.482298e-02],
                       [2.024406e-03, 1.482454e-02, 9.998881e-01]])
T_IMU_VELO = np.array([-8.086759e-01, 3.195559e-01, -7.997231e-01])
LAT0, LON0, ALT0 = 49.011212804408, 8.4228850417969, 112.83492279053


def fmt(a) -> str:
    return " ".join(f"{x:.12e}" for x in np.asarray(a, dtype=np.float64).reshape(-1))


def T_rect4(R: np.ndarray) -> np.ndarray:
    return make_T(R, np.zeros(3))


def T_camx_rect0(cam: int) -> np.ndarray:
    P = P_RECT[cam]
    return make_T(np.eye(3), np.linalg.solve(P[:, :3], P[:, 3]))


def T_cam_velo(cam: int = 2) -> np.ndarray:
    """Ground-truth chain (written independently of the reader's code)."""
    return T_camx_rect0(cam) @ T_rect4(R_RECT_00) @ make_T(R_VELO_CAM, T_VELO_CAM)


def T_velo_imu() -> np.ndarray:
    return make_T(R_IMU_VELO, T_IMU_VELO)


def imu_trajectory(n: int) -> np.ndarray:
    """[n,4,4] T_imu0_imu: ~1 m a frame forward (IMU x), yawing left, a little pitch/roll."""
    out = []
    for i in range(n):
        yaw, pitch, roll = 0.03 * i, 0.004 * np.sin(i), -0.003 * i
        R = so3_exp(np.array([0, 0, yaw])) @ so3_exp(np.array([0, pitch, 0])) @ so3_exp(np.array([roll, 0, 0]))
        t = np.array([1.0 * i, 0.015 * i * i, 0.02 * i])
        out.append(make_T(R, t))
    return np.stack(out)


@dataclass
class RawTruth:
    drive: Path
    T_world_cam2: np.ndarray     # [n,4,4] expected, world = camera 2 of frame 0
    T_world_car: np.ndarray      # [4,4] box centre of the static car
    car_lwh: tuple[float, float, float]
    oxts: np.ndarray             # [n,30]


def write_png(path: Path, value: int = 128, w: int = W, h: int = H) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    img = np.full((h, w, 3), value, np.uint8)
    img[:, : w // 2, 1] = 40
    assert cv2.imwrite(str(path), img)


def write_scan(path: Path, rng: np.random.Generator, n: int = 200) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pts = np.c_[rng.uniform(2, 30, n), rng.uniform(-10, 10, n), rng.uniform(-2, 1, n), rng.uniform(0, 1, n)]
    path.write_bytes(pts.astype(np.float32).tobytes())


def write_calib_raw(day: Path) -> None:
    day.mkdir(parents=True, exist_ok=True)
    lines = ["calib_time: 09-Jan-2012 13:57:47", "corner_dist: 9.950000e-02"]
    for c in range(4):
        lines += [f"S_rect_0{c}: {W} {H}", f"R_rect_0{c}: {fmt(R_RECT_00 if c == 0 else np.eye(3))}",
                  f"P_rect_0{c}: {fmt(P_RECT[c])}"]
    (day / "calib_cam_to_cam.txt").write_text("\n".join(lines) + "\n")
    (day / "calib_velo_to_cam.txt").write_text(
        f"calib_time: 15-Mar-2012 11:37:16\nR: {fmt(R_VELO_CAM)}\nT: {fmt(T_VELO_CAM)}\n"
        "delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n")
    (day / "calib_imu_to_velo.txt").write_text(
        f"calib_time: 25-May-2012 16:47:16\nR: {fmt(R_IMU_VELO)}\nT: {fmt(T_IMU_VELO)}\n")


def oxts_records(n: int) -> np.ndarray:
    T_m_imu0 = mercator_origin(LAT0, LON0, ALT0, 0.02, -0.01, 1.1)
    T_m_imu = T_m_imu0[None] @ imu_trajectory(n)
    # the Mercator scale is cos(lat of frame 0); invert with the same scale
    six = T_world_imu_to_oxts(T_m_imu, LAT0)
    rec = np.zeros((n, 30))
    rec[:, :6] = six
    rec[:, 23:] = [0.5, 0.05, 4, 10, 4, 4, 6]
    return rec


def expected_T_world_cam2(n: int) -> np.ndarray:
    T_imu_cam = invert_T(T_cam_velo(2) @ T_velo_imu())
    T = imu_trajectory(n) @ T_imu_cam[None]
    return invert_T(T[0])[None] @ T


def make_raw_drive(root: Path, n: int = 5, *, oxts: bool = True, lidar: bool = True, tracklets: bool = True,
                   name: str = "2011_09_26_drive_0001_sync", seed: int = 0) -> RawTruth:
    day = root / "2011_09_26"
    write_calib_raw(day)
    drive = day / name
    rng = np.random.default_rng(seed)
    stamps = [f"2011-09-26 13:02:{25 + i // 10:02d}.{(i % 10) * 100000000 + 3456:09d}" for i in range(n)]
    for i in range(n):
        write_png(drive / "image_02" / "data" / f"{i:010d}.png", 60 + 20 * i)
        if lidar:
            write_scan(drive / "velodyne_points" / "data" / f"{i:010d}.bin", rng)
    (drive / "image_02" / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    rec = oxts_records(n)
    if oxts:
        for i in range(n):
            p = drive / "oxts" / "data" / f"{i:010d}.txt"
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(format_oxts_line(rec[i]) + "\n")
        (drive / "oxts" / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    T_world_cam2 = expected_T_world_cam2(n)
    # a parked car 12 m ahead of camera 2 at frame 0, 2 m to the right, heading along the road
    lwh = (4.2, 1.8, 1.5)
    T_world_car = make_T(so3_exp(np.array([0.0, 0.3, 0.0])) @ np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0.0]]).T,
                         np.array([2.0, 0.9, 12.0]))
    if tracklets:
        poses = []
        T_velo_cam2 = invert_T(T_cam_velo(2))
        for i in range(1, n):  # the car's tracklet starts at frame 1
            T_velo_car = T_velo_cam2 @ invert_T(T_world_cam2[i]) @ T_world_car
            R = T_velo_car[:3, :3]
            bottom = T_velo_car[:3, 3] - R[:, 2] * lwh[2] / 2
            rz, ry, rx = np.arctan2(R[1, 0], R[0, 0]), -np.arcsin(R[2, 0]), np.arctan2(R[2, 1], R[2, 2])
            poses.append([*bottom, rx, ry, rz])
        xml = write_tracklets_xml([Tracklet("Car", lwh, 1, np.array(poses)),
                                   Tracklet("Pedestrian", (0.8, 0.6, 1.7), 0,
                                            np.array([[8.0, 3.0, -1.6, 0, 0, 0.5]] * 2))])
        (drive / "tracklet_labels.xml").write_text(xml)
    return RawTruth(drive, T_world_cam2, T_world_car, lwh, rec)


def make_odometry(root: Path, n: int = 6, *, cam_dirs: tuple[int, ...] = (0, 2), times: bool = True,
                  lidar: bool = False, seq: str = "07") -> tuple[Path, np.ndarray]:
    """sequences/<seq>/ + poses/<seq>.txt; returns (seq_dir, T_world_cam0 as written)."""
    seq_dir = root / "sequences" / seq
    rng = np.random.default_rng(1)
    for i in range(n):
        for c in cam_dirs:
            write_png(seq_dir / f"image_{c}" / f"{i:06d}.png", 50 + 10 * i)
        if lidar:
            write_scan(seq_dir / "velodyne" / f"{i:06d}.bin", rng)
    calib = "".join(f"P{c}: {fmt(P_RECT[c])}\n" for c in range(4))
    calib += f"Tr: {fmt((T_rect4(R_RECT_00) @ make_T(R_VELO_CAM, T_VELO_CAM))[:3])}\n"
    (seq_dir / "calib.txt").write_text(calib)
    if times:
        (seq_dir / "times.txt").write_text("".join(f"{0.103 * i:.6e}\n" for i in range(n)))
    T = np.stack([make_T(so3_exp(np.array([0, 0.02 * i, 0])), [0.1 * i, 0.01 * i, 1.2 * i]) for i in range(n)])
    (root / "poses").mkdir(parents=True, exist_ok=True)
    (root / "poses" / f"{seq}.txt").write_text(format_kitti_poses(T))
    return seq_dir, T


def make_tracking(root: Path, n: int = 5, seq: str = "0003") -> tuple[Path, np.ndarray, np.ndarray, tuple]:
    """Tracking root; returns (root, expected T_world_cam2 [n,4,4], T_world_car [4,4], car (h, w, l))."""
    rng = np.random.default_rng(2)
    for i in range(n):
        write_png(root / "image_02" / seq / f"{i:06d}.png", 80 + 5 * i)
        write_scan(root / "velodyne" / seq / f"{i:06d}.bin", rng)
    (root / "calib").mkdir(parents=True, exist_ok=True)
    tr_velo = make_T(R_VELO_CAM, T_VELO_CAM)[:3]
    (root / "calib" / f"{seq}.txt").write_text(
        "".join(f"P{c}: {fmt(P_RECT[c])}\n" for c in range(4))
        + f"R_rect {fmt(R_RECT_00)}\nTr_velo_cam {fmt(tr_velo)}\nTr_imu_velo {fmt(T_velo_imu()[:3])}\n")
    rec = oxts_records(n)
    (root / "oxts").mkdir(parents=True, exist_ok=True)
    (root / "oxts" / f"{seq}.txt").write_text("".join(format_oxts_line(r) + "\n" for r in rec))
    T_world_cam2 = expected_T_world_cam2(n)
    # a static car: centre in world, heading along world +z (forward of camera 2 at frame 0)
    h, w, l = 1.5, 1.7, 4.0
    T_world_car = make_T(np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0.0]]), np.array([-2.5, 0.8, 15.0]))
    T_rect0_cam2 = invert_T(T_camx_rect0(2))
    lines = []
    for i in range(n):
        T_rect0_car = T_rect0_cam2 @ invert_T(T_world_cam2[i]) @ T_world_car
        fwd = T_rect0_car[:3, 0]
        ry = np.arctan2(-fwd[2], fwd[0])
        bottom = T_rect0_car[:3, 3] + np.array([0, h / 2, 0])
        lines.append(f"{i} 0 Car 0 0 -1.5 10.0 5.0 40.0 20.0 {h} {w} {l} {bottom[0]:.9f} {bottom[1]:.9f} "
                     f"{bottom[2]:.9f} {ry:.9f}")
        lines.append(f"{i} -1 DontCare -1 -1 -10 1 1 5 5 -1 -1 -1 -1000 -1000 -1000 -10")
    (root / "label_02").mkdir(parents=True, exist_ok=True)
    (root / "label_02" / f"{seq}.txt").write_text("\n".join(lines) + "\n")
    return root, T_world_cam2, T_world_car, (h, w, l)
