"""OXTS lines from generator poses (the inverse of the KITTI devkit's
convertOxtsToPose), and that conversion itself for round-trip checks.

The devkit maps (lat, lon, alt) to metres by a Mercator projection with scale
s = cos(lat0) of the first frame: x = s * lon * pi * er / 180,
y = s * er * log(tan((90 + lat) * pi / 360)), z = alt, and builds
T_i = [Rz(yaw) Ry(pitch) Rx(roll) | (x, y, z)], then T_0^-1 T_i. Writing
lat/lon from generator positions through the inverse projection makes that
chain return the generator's poses exactly (up to print precision).
"""
from __future__ import annotations

import numpy as np

EARTH_RADIUS = 6378137.0

DATAFORMAT = """lat:   latitude of the oxts-unit (deg)
lon:   longitude of the oxts-unit (deg)
alt:   altitude of the oxts-unit (m)
roll:  roll angle (rad),    0 = level, positive = left side up,      range: -pi   .. +pi
pitch: pitch angle (rad),   0 = level, positive = front down,        range: -pi/2 .. +pi/2
yaw:   heading (rad),       0 = east,  positive = counter clockwise, range: -pi   .. +pi
vn:    velocity towards north (m/s)
ve:    velocity towards east (m/s)
vf:    forward velocity, i.e. parallel to earth-surface (m/s)
vl:    leftward velocity, i.e. parallel to earth-surface (m/s)
vu:    upward velocity, i.e. perpendicular to earth-surface (m/s)
ax:    acceleration in x, i.e. in direction of vehicle front (m/s^2)
ay:    acceleration in y, i.e. in direction of vehicle left (m/s^2)
az:    acceleration in z, i.e. in direction of vehicle top (m/s^2)
af:    forward acceleration (m/s^2)
al:    leftward acceleration (m/s^2)
au:    upward acceleration (m/s^2)
wx:    angular rate around x (rad/s)
wy:    angular rate around y (rad/s)
wz:    angular rate around z (rad/s)
wf:    angular rate around forward axis (rad/s)
wl:    angular rate around leftward axis (rad/s)
wu:    angular rate around upward axis (rad/s)
pos_accuracy:  velocity accuracy (north/east in m)
vel_accuracy:  velocity accuracy (north/east in m/s)
navstat:       navigation status (see navstat_to_string)
numsats:       number of satellites tracked by primary GPS receiver
posmode:       position mode of primary GPS receiver (see gps_mode_to_string)
velmode:       velocity mode of primary GPS receiver (see gps_mode_to_string)
orimode:       orientation mode of primary GPS receiver (see gps_mode_to_string)
"""


def rpy_from_R(R: np.ndarray) -> tuple[float, float, float]:
    """R = Rz(yaw) Ry(pitch) Rx(roll) -> (roll, pitch, yaw)."""
    pitch = float(np.arcsin(-np.clip(R[2, 0], -1.0, 1.0)))
    roll = float(np.arctan2(R[2, 1], R[2, 2]))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return roll, pitch, yaw


def R_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _log_so3(R: np.ndarray) -> np.ndarray:
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    a = np.arccos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w * (0.5 if a < 1e-9 else a / (2 * np.sin(a)))


def oxts_records(T_G_imu_at, times: np.ndarray, lat0: float, lon0: float, alt0: float) -> np.ndarray:
    """[F,30] OXTS values for the IMU poses T_G_imu_at(t) (G: x east, y north,
    z up) at `times`; velocities, accelerations (specific force, gravity
    included as the unit measures it) and rates by central differences."""
    scale = np.cos(np.deg2rad(lat0))
    mx0 = scale * lon0 * np.pi * EARTH_RADIUS / 180.0
    my0 = scale * EARTH_RADIUS * np.log(np.tan((90.0 + lat0) * np.pi / 360.0))
    T0 = T_G_imu_at(times[0])
    out = np.zeros((len(times), 30))
    h = 0.05   # s; wider than the road's sample spacing, so derivatives are smooth
    for i, t in enumerate(times):
        T = T_G_imu_at(t)
        Tm, Tp = T_G_imu_at(t - h), T_G_imu_at(t + h)
        p = T[:3, 3] - T0[:3, 3]
        mx, my = mx0 + p[0], my0 + p[1]
        lon = mx * 180.0 / (np.pi * EARTH_RADIUS * scale)
        lat = 360.0 / np.pi * np.arctan(np.exp(my / (scale * EARTH_RADIUS))) - 90.0
        alt = alt0 + p[2]
        roll, pitch, yaw = rpy_from_R(T[:3, :3])
        v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        a = (Tp[:3, 3] - 2 * T[:3, 3] + Tm[:3, 3]) / (h * h)
        f_world = a + np.array([0.0, 0.0, 9.81])
        R = T[:3, :3]
        Ryaw = R_from_rpy(0.0, 0.0, yaw)
        v_h = Ryaw.T @ v
        a_body = R.T @ f_world
        a_h = Ryaw.T @ f_world
        w_body = _log_so3(Tm[:3, :3].T @ Tp[:3, :3]) / (2 * h)
        w_h = Ryaw.T @ (R @ w_body)
        out[i, :6] = [lat, lon, alt, roll, pitch, yaw]
        out[i, 6:11] = [v[1], v[0], v_h[0], v_h[1], v[2]]
        out[i, 11:17] = [*a_body, *a_h]
        out[i, 17:23] = [*w_body, *w_h]
        out[i, 23:30] = [0.05, 0.02, 4, 11, 4, 4, 0]
    return out


def format_oxts_line(rec: np.ndarray) -> str:
    vals = [f"{float(v):.15g}" for v in rec[:25]] + [str(int(v)) for v in rec[25:]]
    return " ".join(vals) + "\n"


def oxts_to_T_world_imu(records: np.ndarray) -> np.ndarray:
    """The KITTI devkit's convertOxtsToPose: [F,30] -> [F,4,4], first pose = I."""
    records = np.asarray(records, dtype=np.float64)
    scale = np.cos(records[0, 0] * np.pi / 180.0)
    out = np.zeros((len(records), 4, 4))
    T0_inv = None
    for i, r in enumerate(records):
        tx = scale * r[1] * np.pi * EARTH_RADIUS / 180.0
        ty = scale * EARTH_RADIUS * np.log(np.tan((90.0 + r[0]) * np.pi / 360.0))
        T = np.eye(4)
        T[:3, :3] = R_from_rpy(r[3], r[4], r[5])
        T[:3, 3] = [tx, ty, r[2]]
        if T0_inv is None:
            T0_inv = np.linalg.inv(T)
        out[i] = T0_inv @ T
    return out
