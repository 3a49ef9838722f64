"""Triangulated points as the background initialiser of a LiDAR-free build.

The trainer's registry (gsmap.scene.init_points) looks initialisers up by name;
`register()` adds this one as "triangulated":

    from gsmap.sfm.init import register; register()

so `gsmap build --init triangulated` (or `auto` on a drive without LiDAR)
triangulates the training frames on the fly. With `--init-points
POINTS/points.ply` the trainer reads a `gsmap triangulate` result instead.
"""
from __future__ import annotations

import tempfile

import numpy as np

from gsmap.errors import InputError
from gsmap.sfm.config import TriangulateConfig


def triangulated_points(drive, frame_ids, settings, boxes=None, images=None, sky=None,
                        config: TriangulateConfig | None = None):
    """InitPoints (xyz [N,3] world, rgb [N,3] in [0,1], source "triangulated") from the
    training frames `frame_ids` of `drive`; points inside the boxes of dynamic
    instances removed, at most settings.max_points (seeded random subset)."""
    from gsmap.scene.init_points import InitPoints
    from gsmap.sfm.model import load_points
    from gsmap.sfm.triangulate import triangulate_drive

    sub = drive.subset(sorted(int(i) for i in frame_ids))
    with tempfile.TemporaryDirectory(prefix="gsmap_triangulate_") as tmp:
        triangulate_drive(sub, tmp, config or TriangulateConfig())
        xyz, rgb, _err = load_points(tmp)
    if len(xyz) == 0:
        raise InputError("triangulation of the training frames gave no points", drive.root,
                         "check the poses, or use more frames / --init-points")
    xyz, rgb = select_points(xyz, rgb, settings, boxes)
    return InitPoints(xyz, rgb.astype(np.float64) / 255.0, "triangulated")


def select_points(xyz: np.ndarray, rgb: np.ndarray, settings, boxes=None) -> tuple[np.ndarray, np.ndarray]:
    """Drop points [N,3] inside dynamic boxes ({frame: [(T_obj_world, half size)]}),
    then keep at most settings.max_points (seeded random subset)."""
    from gsmap.scene.init_points import in_boxes

    if boxes:
        all_boxes = [b for bs in boxes.values() for b in bs]
        if all_boxes:
            keep = ~in_boxes(xyz, all_boxes, getattr(settings, "box_margin", 0.25))
            xyz, rgb = xyz[keep], rgb[keep]
    max_points = getattr(settings, "max_points", None)
    if max_points and len(xyz) > max_points:
        rng = np.random.default_rng(getattr(settings, "seed", 0))
        idx = np.sort(rng.choice(len(xyz), max_points, replace=False))
        xyz, rgb = xyz[idx], rgb[idx]
    return xyz, rgb


def register() -> None:
    """Make "triangulated" available to the trainer's initialiser registry."""
    from gsmap.scene.init_points import register_initialiser

    register_initialiser("triangulated", triangulated_points)
