"""KITTI tracking label_02/<seq>.txt -> per-track boxes in rectified camera 0.

Columns (17; an 18th score column, as in tracking results, is accepted):
frame, track_id, type, truncated, occluded, alpha, bbox left top right bottom,
h, w, l, x, y, z (bottom centre of the box in rectified camera 0), ry
(rotation about the camera y axis; ry = 0 points the box's length along
camera x). DontCare rows (track_id -1) are ignored.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import make_T
from gsmap.kitti.text import parse_number, parse_numbers, read_text

_INT = re.compile(r"-?\d{1,9}", re.ASCII)
_TYPE = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,31}", re.ASCII)
IGNORED_TYPES = ("DontCare",)


@dataclass
class LabelTrack:
    track_id: int
    label: str
    frames: list[int] = field(default_factory=list)       # frame numbers
    boxes: list[np.ndarray] = field(default_factory=list)  # [7] h w l x y z ry per frame


def _int(tok: str, path: Path, where: str) -> int:
    if not _INT.fullmatch(tok):
        raise InputError(f"{where}: expected an integer, got {tok[:20]!r}", path)
    return int(tok)


def parse_label_02(text: str, path: str | Path) -> dict[int, LabelTrack]:
    """Tracks by id, each with its frames in file order."""
    path = Path(path)
    tracks: dict[int, LabelTrack] = {}
    seen: set[tuple[int, int]] = set()
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        toks = s.split()
        if len(toks) not in (17, 18):
            raise InputError(f"line {lineno}: expected 17 columns, got {len(toks)}", path)
        where = f"line {lineno}"
        frame = _int(toks[0], path, f"{where}, column 1 (frame)")
        tid = _int(toks[1], path, f"{where}, column 2 (track id)")
        label = toks[2]
        if not _TYPE.fullmatch(label):
            raise InputError(f"{where}: invalid object type {label[:20]!r}", path)
        if frame < 0:
            raise InputError(f"{where}: negative frame number {frame}", path)
        vals = parse_numbers(toks[3:17], path, where)
        if len(toks) == 18:
            parse_number(toks[17], path, f"{where}, column 18 (score)")
        if label in IGNORED_TYPES or tid < 0:
            continue
        h, w, l, x, y, z, ry = vals[7:14]
        if not all(0 < v < 100 for v in (h, w, l)):
            raise InputError(f"{where}: box size h={h:g} w={w:g} l={l:g} must be in (0, 100) m", path)
        if max(abs(x), abs(y), abs(z)) > 1e4 or abs(ry) > 10:
            raise InputError(f"{where}: box location or ry out of range", path)
        if (tid, frame) in seen:
            raise InputError(f"{where}: track {tid} appears twice in frame {frame}", path)
        seen.add((tid, frame))
        tr = tracks.setdefault(tid, LabelTrack(tid, label))
        if tr.label != label:
            raise InputError(f"{where}: track {tid} changes type from {tr.label} to {label}", path)
        tr.frames.append(frame)
        tr.boxes.append(vals[7:14].copy())
    return tracks


def read_label_02(path: str | Path) -> dict[int, LabelTrack]:
    return parse_label_02(read_text(path, "label file"), path)


def T_rect0_obj(h: float, w: float, l: float, x: float, y: float, z: float, ry: float) -> np.ndarray:
    """[4,4] rectified camera 0 <- box centre frame (x forward along l, y left, z up).

    In camera coordinates (y down) the box's forward axis is Ry(ry) e_x, up is -e_y,
    left = up x forward; the centre sits h/2 above the bottom centre (x, y, z).
    """
    c, s = np.cos(ry), np.sin(ry)
    fwd = np.array([c, 0.0, -s])
    up = np.array([0.0, -1.0, 0.0])
    left = np.cross(up, fwd)
    R = np.stack([fwd, left, up], axis=1)
    return make_T(R, np.array([x, y - h / 2.0, z]))
