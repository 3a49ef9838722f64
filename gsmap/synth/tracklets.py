"""KITTI raw tracklet_labels.xml (boost::serialization XML archive, as the
KITTI devkit writes and its readers parse).

Per tracklet: objectType, h, w, l, first_frame and one pose per frame from
first_frame on: tx, ty, tz = bottom centre of the box in the Velodyne frame of
that frame, rx, ry, rz = Euler angles (R = Rz Ry Rx) of the box in that frame,
state (2 = labeled), occlusion (0 visible .. 3 unknown/hidden), truncation
(0 in image, 1 truncated, 2 out of image).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from gsmap.geometry import transform_points


@dataclass
class TrackletPose:
    tx: float
    ty: float
    tz: float
    rx: float
    ry: float
    rz: float
    occlusion: int = 0
    truncation: int = 0
    state: int = 2


@dataclass
class Tracklet:
    object_type: str
    h: float
    w: float
    l: float
    first_frame: int
    poses: list[TrackletPose] = field(default_factory=list)


def _f(x: float) -> str:
    return f"{float(x):.17g}"


def tracklets_xml(tracklets: list[Tracklet]) -> str:
    L = ['<?xml version="1.0" encoding="UTF-8" standalone="yes" ?>', "<!DOCTYPE boost_serialization>",
         '<boost_serialization signature="serialization::archive" version="9">',
         '<tracklets class_id="0" tracking_level="0" version="0">',
         f"\t<count>{len(tracklets)}</count>", "\t<item_version>1</item_version>"]
    first_pose = True
    for k, tr in enumerate(tracklets):
        L.append('\t<item class_id="1" tracking_level="0" version="1">' if k == 0 else "\t<item>")
        L += [f"\t\t<objectType>{tr.object_type}</objectType>", f"\t\t<h>{_f(tr.h)}</h>", f"\t\t<w>{_f(tr.w)}</w>",
              f"\t\t<l>{_f(tr.l)}</l>", f"\t\t<first_frame>{tr.first_frame}</first_frame>"]
        L.append('\t\t<poses class_id="2" tracking_level="0" version="0">' if k == 0 else "\t\t<poses>")
        L += [f"\t\t\t<count>{len(tr.poses)}</count>", "\t\t\t<item_version>2</item_version>"]
        for p in tr.poses:
            L.append('\t\t\t<item class_id="3" tracking_level="0" version="2">' if first_pose else "\t\t\t<item>")
            first_pose = False
            L += [f"\t\t\t\t<tx>{_f(p.tx)}</tx>", f"\t\t\t\t<ty>{_f(p.ty)}</ty>", f"\t\t\t\t<tz>{_f(p.tz)}</tz>",
                  f"\t\t\t\t<rx>{_f(p.rx)}</rx>", f"\t\t\t\t<ry>{_f(p.ry)}</ry>", f"\t\t\t\t<rz>{_f(p.rz)}</rz>",
                  f"\t\t\t\t<state>{p.state}</state>", f"\t\t\t\t<occlusion>{p.occlusion}</occlusion>",
                  "\t\t\t\t<occlusion_kf>0</occlusion_kf>", f"\t\t\t\t<truncation>{p.truncation}</truncation>",
                  "\t\t\t\t<amt_occlusion>0</amt_occlusion>", "\t\t\t\t<amt_occlusion_kf>-1</amt_occlusion_kf>",
                  "\t\t\t\t<amt_border_l>0</amt_border_l>", "\t\t\t\t<amt_border_r>0</amt_border_r>",
                  "\t\t\t\t<amt_border_kf>-1</amt_border_kf>", "\t\t\t</item>"]
        L += ["\t\t</poses>", "\t\t<finished>1</finished>", "\t</item>"]
    L += ["</tracklets>", "</boost_serialization>"]
    return "\n".join(L) + "\n"


def occlusion_truncation(size_lwh, T_cam_obj: np.ndarray, K: np.ndarray, W: int, H: int,
                         visible_px: int) -> tuple[int, int]:
    """(occlusion 0..3, truncation 0..2) from the projected box and the pixels
    the object really covers in the instance mask (T_cam_obj: box bottom centre)."""
    l, w, h = size_lwh
    x, y, z = np.meshgrid([-l / 2, l / 2], [-w / 2, w / 2], [0.0, h], indexing="ij")
    corners = transform_points(T_cam_obj, np.stack([x.ravel(), y.ravel(), z.ravel()], 1))
    front = corners[:, 2] > 0.1
    if not front.any():
        return 3, 2
    uv = corners[front] @ K.T
    uv = uv[:, :2] / uv[:, 2:3]
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
    trunc = 0 if (inside.all() and front.all()) else (2 if not inside.any() and visible_px == 0 else 1)
    if visible_px == 0:
        return 3, trunc
    hull = cv2.convexHull(np.clip(uv, [-W, -H], [2 * W, 2 * H]).astype(np.float32))
    poly = cv2.intersectConvexConvex(hull, np.array([[0, 0], [W - 1, 0], [W - 1, H - 1], [0, H - 1]], np.float32))[1]
    area = max(float(cv2.contourArea(poly)) if poly is not None else 0.0, 1.0)
    frac = visible_px / area
    return (0 if frac > 0.6 else 1 if frac > 0.25 else 2), trunc
