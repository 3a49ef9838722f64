"""KITTI raw tracklet_labels.xml (boost serialization) -> tracklets.

Each tracklet: objectType, box size h, w, l, first_frame and one pose per
frame: tx, ty, tz (bottom centre of the box in the Velodyne frame) and
rx, ry, rz (the box rotation, R = Rz(rz) Ry(ry) Rx(rx); KITTI only sets rz).
The box frame is x forward along l, y left along w, z up along h.
"""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import make_T, rot_x, rot_y, rot_z
from gsmap.kitti.text import parse_number, read_bytes

POSE_TAGS = ("tx", "ty", "tz", "rx", "ry", "rz")
# raw tracklets write "Person (sitting)" where the benchmarks write Person_sitting
LABEL_ALIASES = {"Person (sitting)": "Person_sitting"}
_INT = re.compile(r"\d{1,9}", re.ASCII)


@dataclass(frozen=True)
class Tracklet:
    object_type: str
    size_lwh: tuple[float, float, float]   # (l, w, h) metres
    first_frame: int                        # frame number of poses[0] in the drive
    poses: np.ndarray                       # [n,6] tx ty tz rx ry rz

    def T_velo_obj(self) -> np.ndarray:
        """[n,4,4] Velodyne <- box centre (bottom centre lifted by h/2 along the box z)."""
        h = self.size_lwh[2]
        out = np.empty((len(self.poses), 4, 4))
        for i, (tx, ty, tz, rx, ry, rz) in enumerate(self.poses):
            R = rot_z(rz) @ rot_y(ry) @ rot_x(rx)
            out[i] = make_T(R, np.array([tx, ty, tz]) + R[:, 2] * (h / 2.0))
        return out


def _child(elem: ET.Element, tag: str, path: Path, where: str) -> ET.Element:
    c = elem.find(tag)
    if c is None:
        raise InputError(f"{where}: missing <{tag}>", path)
    return c


def _text(elem: ET.Element, tag: str, path: Path, where: str) -> str:
    t = _child(elem, tag, path, where).text
    if t is None or not t.strip():
        raise InputError(f"{where}: empty <{tag}>", path)
    return t.strip()


def _float(elem: ET.Element, tag: str, path: Path, where: str) -> float:
    return parse_number(_text(elem, tag, path, where), path, f"{where} <{tag}>")


def _int(elem: ET.Element, tag: str, path: Path, where: str) -> int:
    t = _text(elem, tag, path, where)
    if not _INT.fullmatch(t):
        raise InputError(f"{where}: <{tag}> must be a non-negative integer, got {t[:20]!r}", path)
    return int(t)


def _items(parent: ET.Element, path: Path, where: str) -> list[ET.Element]:
    items = parent.findall("item")
    cnt = parent.find("count")
    if cnt is not None:
        n = _int(parent, "count", path, where)
        if n != len(items):
            raise InputError(f"{where}: <count> says {n} but there are {len(items)} items (truncated file?)", path)
    return items


def parse_tracklets_xml(data: bytes, path: str | Path) -> list[Tracklet]:
    path = Path(path)
    if b"<!ENTITY" in data:
        raise InputError("XML entity declarations are not allowed in tracklet files", path)
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        raise InputError(f"malformed XML: {e}", path) from None
    except (ValueError, LookupError, UnicodeError, RecursionError) as e:  # odd encodings, nesting
        raise InputError(f"malformed XML: {type(e).__name__}: {e}", path) from None
    tracklets = root if root.tag == "tracklets" else root.find("tracklets")
    if tracklets is None:
        raise InputError("no <tracklets> element: not a KITTI tracklet file", path)
    out: list[Tracklet] = []
    for k, item in enumerate(_items(tracklets, path, "<tracklets>")):
        where = f"tracklet {k}"
        obj_type = _text(item, "objectType", path, where)
        if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_ ()\-]{0,31}", obj_type):
            raise InputError(f"{where}: invalid objectType {obj_type[:20]!r}", path)
        obj_type = LABEL_ALIASES.get(obj_type, obj_type)
        h, w, l = (_float(item, t, path, where) for t in ("h", "w", "l"))
        if not all(0 < v < 100 for v in (h, w, l)):
            raise InputError(f"{where}: box size h={h:g} w={w:g} l={l:g} must be in (0, 100) m", path)
        first = _int(item, "first_frame", path, where)
        pose_items = _items(_child(item, "poses", path, where), path, f"{where} <poses>")
        poses = np.empty((len(pose_items), 6))
        for j, p in enumerate(pose_items):
            poses[j] = [_float(p, t, path, f"{where} pose {j}") for t in POSE_TAGS]
        if len(poses) and (np.abs(poses[:, :3]).max() > 1e4 or np.abs(poses[:, 3:]).max() > 10):
            raise InputError(f"{where}: pose out of range (|t| <= 1e4 m, angles in radians)", path)
        out.append(Tracklet(obj_type, (l, w, h), first, poses))
    return out


def read_tracklets(path: str | Path) -> list[Tracklet]:
    return parse_tracklets_xml(read_bytes(path, "tracklet file"), path)


def write_tracklets_xml(tracklets: list[Tracklet]) -> str:
    """The XML KITTI's devkit writes (used by tests and by whoever makes drives)."""
    lines = ['<?xml version="1.0" encoding="UTF-8" standalone="yes" ?>', "<!DOCTYPE boost_serialization>",
             '<boost_serialization signature="serialization::archive" version="9">',
             '<tracklets class_id="0" tracking_level="0" version="0">',
             f"\t<count>{len(tracklets)}</count>", "\t<item_version>1</item_version>"]
    for t in tracklets:
        l, w, h = t.size_lwh
        lines += ['\t<item class_id="1" tracking_level="0" version="1">',
                  f"\t\t<objectType>{t.object_type}</objectType>",
                  f"\t\t<h>{h:.6f}</h>", f"\t\t<w>{w:.6f}</w>", f"\t\t<l>{l:.6f}</l>",
                  f"\t\t<first_frame>{t.first_frame}</first_frame>",
                  '\t\t<poses class_id="2" tracking_level="0" version="0">',
                  f"\t\t\t<count>{len(t.poses)}</count>", "\t\t\t<item_version>2</item_version>"]
        for p in t.poses:
            vals = "".join(f"<{tag}>{v:.9f}</{tag}>" for tag, v in zip(POSE_TAGS, p))
            lines.append(f'\t\t\t<item class_id="3" tracking_level="0" version="2">{vals}<state>1</state>'
                         "<occlusion>0</occlusion><occlusion_kf>0</occlusion_kf><truncation>0</truncation>"
                         "<amt_occlusion>-1</amt_occlusion><amt_occlusion_kf>-1</amt_occlusion_kf>"
                         "<amt_border_l>-1</amt_border_l><amt_border_r>-1</amt_border_r>"
                         "<amt_border_kf>-1</amt_border_kf></item>")
        lines += ["\t\t</poses>", "\t\t<finished>1</finished>", "\t</item>"]
    lines += ["</tracklets>", "</boost_serialization>", ""]
    return "\n".join(lines)
