"""OXTS (GNSS/IMU) records -> T_world_imu, and KITTI timestamp files.

Mercator projection as the KITTI devkit's convertOxtsToPose: scale
s = cos(lat0), tx = s er lon pi/180, ty = s er log(tan((90 + lat) pi/360)),
tz = alt, R = Rz(yaw) Ry(pitch) Rx(roll), er = 6378137 m. The absolute
Mercator frame is kept; readers re-base to the first camera.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import rot_x, rot_y, rot_z
from gsmap.kitti.text import check_finite_poses, numeric_rows, parse_numbers, read_text

EARTH_RADIUS = 6378137.0
OXTS_FIELDS = (
    "lat", "lon", "alt", "roll", "pitch", "yaw", "vn", "ve", "vf", "vl", "vu", "ax", "ay", "az", "af", "al",
    "au", "wx", "wy", "wz", "wf", "wl", "wu", "pos_accuracy", "vel_accuracy", "navstat", "numsats", "posmode",
    "velmode", "orimode",
)


def parse_oxts_text(text: str, path: str | Path) -> np.ndarray:
    """Lines of 30 values -> [N,30] float64, with lat/lon/angles range-checked."""
    rows = numeric_rows(text, path, 30, what="OXTS records")
    _check_ranges(rows, path)
    return rows


def read_oxts_file(path: str | Path) -> np.ndarray:
    """One file of OXTS lines (tracking: oxts/<seq>.txt) -> [N,30]."""
    return parse_oxts_text(read_text(path, "OXTS file"), path)


def read_oxts_record(path: str | Path) -> np.ndarray:
    """Raw: oxts/data/<frame>.txt holds exactly one record -> [30]."""
    rows = parse_oxts_text(read_text(path, "OXTS file"), path)
    if len(rows) != 1:
        raise InputError(f"expected one OXTS record, got {len(rows)} lines", path)
    return rows[0]


def _check_ranges(rows: np.ndarray, path: str | Path) -> None:
    for i, r in enumerate(rows):
        lat, lon, alt, roll, pitch, yaw = r[:6]
        if not abs(lat) < 85.0:
            raise InputError(f"record {i + 1}: latitude {lat:g} outside the Mercator range (-85, 85) degrees", path)
        if not abs(lon) <= 180.0:
            raise InputError(f"record {i + 1}: longitude {lon:g} outside [-180, 180] degrees", path)
        if not abs(alt) < 1e5:
            raise InputError(f"record {i + 1}: altitude {alt:g} m is implausible", path)
        if not max(abs(roll), abs(pitch), abs(yaw)) <= 10.0:
            raise InputError(f"record {i + 1}: roll/pitch/yaw must be radians (|angle| <= 10)", path)


def oxts_to_T_world_imu(oxts: np.ndarray, lat0: float | None = None, path: str | Path = "oxts") -> np.ndarray:
    """[N,30] records -> [N,4,4] T_mercator_imu (Mercator scale from lat0, default the first record)."""
    oxts = np.atleast_2d(np.asarray(oxts, dtype=np.float64))
    lat0 = float(oxts[0, 0]) if lat0 is None else float(lat0)
    s = np.cos(np.deg2rad(lat0))
    T = np.tile(np.eye(4), (len(oxts), 1, 1))
    with np.errstate(all="ignore"):
        for i, r in enumerate(oxts):
            lat, lon, alt, roll, pitch, yaw = r[:6]
            T[i, 0, 3] = s * EARTH_RADIUS * lon * np.pi / 180.0
            T[i, 1, 3] = s * EARTH_RADIUS * np.log(np.tan((90.0 + lat) * np.pi / 360.0))
            T[i, 2, 3] = alt
            T[i, :3, :3] = rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)
    return check_finite_poses(T, path, "OXTS poses")


def T_world_imu_to_oxts(T_mercator_imu: np.ndarray, lat0: float) -> np.ndarray:
    """Inverse of `oxts_to_T_world_imu`: [N,4,4] Mercator poses -> [N,6] lat, lon, alt, roll, pitch, yaw
    (for writers of KITTI drives; the other 24 OXTS fields are the writer's business)."""
    T = np.atleast_3d(np.asarray(T_mercator_imu, dtype=np.float64)).reshape(-1, 4, 4)
    s = np.cos(np.deg2rad(lat0))
    out = np.empty((len(T), 6))
    out[:, 1] = T[:, 0, 3] / (s * EARTH_RADIUS) * 180.0 / np.pi
    out[:, 0] = np.arctan(np.exp(T[:, 1, 3] / (s * EARTH_RADIUS))) * 360.0 / np.pi - 90.0
    out[:, 2] = T[:, 2, 3]
    R = T[:, :3, :3]
    out[:, 4] = -np.arcsin(np.clip(R[:, 2, 0], -1.0, 1.0))            # pitch
    out[:, 3] = np.arctan2(R[:, 2, 1], R[:, 2, 2])                     # roll
    out[:, 5] = np.arctan2(R[:, 1, 0], R[:, 0, 0])                     # yaw
    return out


def mercator_origin(lat: float, lon: float, alt: float, roll: float = 0.0, pitch: float = 0.0,
                    yaw: float = 0.0) -> np.ndarray:
    """T_mercator_imu [4,4] of one GNSS/IMU reading (scale from its own latitude)."""
    rec = np.zeros(30)
    rec[:6] = [lat, lon, alt, roll, pitch, yaw]
    return oxts_to_T_world_imu(rec[None])[0]


def format_oxts_line(values: np.ndarray) -> str:
    """30 values -> one OXTS line (lat/lon with 12 decimals: 1e-12 deg is 0.1 um)."""
    v = np.asarray(values, dtype=np.float64).reshape(30)
    parts = [f"{v[0]:.12f}", f"{v[1]:.12f}"] + [f"{x:.15g}" for x in v[2:25]] + [str(int(x)) for x in v[25:]]
    return " ".join(parts)


# ---------------------------------------------------------------- timestamps

_STAMP = re.compile(r"(\d{4})-(\d{2})-(\d{2})[ T](\d{2}):(\d{2}):(\d{2}(?:\.\d+)?)", re.ASCII)


def parse_timestamps_text(text: str, path: str | Path) -> np.ndarray:
    """KITTI raw 'YYYY-MM-DD HH:MM:SS.fffffffff' lines, or plain seconds (odometry times.txt)
    -> [N] float64 seconds (the raw form: since midnight of the first line's day)."""
    out: list[float] = []
    day0: int | None = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        m = _STAMP.fullmatch(s)
        if m:
            y, mo, d, hh, mm = (int(g) for g in m.groups()[:5])
            sec = float(m.group(6))
            if not (1 <= mo <= 12 and 1 <= d <= 31 and hh < 24 and mm < 60 and sec < 61):
                raise InputError(f"line {lineno}: invalid date/time {s!r}", path)
            # seconds since midnight of the first line's day: small numbers keep float64 at ns precision
            days = _days_from_civil(y, mo, d)
            day0 = days if day0 is None else day0
            out.append((days - day0) * 86400.0 + hh * 3600.0 + mm * 60.0 + sec)
        else:
            toks = s.split()
            if len(toks) != 1:
                raise InputError(f"line {lineno}: expected a timestamp, got {len(toks)} values", path)
            out.append(float(parse_numbers(toks, path, f"line {lineno}")[0]))
    if not out:
        raise InputError("no timestamps in file (empty)", path)
    t = np.asarray(out)
    if np.any(np.diff(t) < 0):
        i = int(np.argmax(np.diff(t) < 0))
        raise InputError(f"timestamps go backwards at line {i + 2}", path)
    return t


def read_timestamps(path: str | Path) -> np.ndarray:
    return parse_timestamps_text(read_text(path, "timestamps file"), path)


def _days_from_civil(y: int, m: int, d: int) -> int:
    """Days since 1970-01-01 (Howard Hinnant's algorithm; no datetime range limits)."""
    y -= m <= 2
    era = (y if y >= 0 else y - 399) // 400
    yoe = y - era * 400
    doy = (153 * (m + (-3 if m > 2 else 9)) + 2) // 5 + d - 1
    doe = yoe * 365 + yoe // 4 - yoe // 100 + doy
    return era * 146097 + doe - 719468
