"""Triangulated points as the trainer's LiDAR-free background initialiser."""
from __future__ import annotations

import numpy as np

from gsmap.geometry import make_T


def test_initialiser_gives_coloured_points(tiny_drive):
    from gsmap.scene.init_points import INITIALISERS, InitSettings
    from gsmap.sfm.init import register, triangulated_points

    pts = triangulated_points(tiny_drive, list(range(len(tiny_drive.frames))), InitSettings(max_points=100_000))
    assert pts.source == "triangulated" and len(pts.xyz) > 30
    assert pts.rgb.shape == pts.xyz.shape and pts.rgb.min() >= 0 and pts.rgb.max() <= 1 and pts.rgb.std() > 0
    before = INITIALISERS.get("triangulated")
    try:
        register()
        assert INITIALISERS["triangulated"] is triangulated_points
    finally:   # leave the registry as the other tests expect it
        if before is None:
            INITIALISERS.pop("triangulated", None)
        else:
            INITIALISERS["triangulated"] = before


def test_points_in_dynamic_boxes_are_dropped_and_count_capped():
    from gsmap.scene.init_points import InitSettings
    from gsmap.sfm.init import select_points

    rng = np.random.default_rng(0)
    xyz = rng.uniform(-10, 10, (500, 3))
    rgb = rng.integers(0, 256, (500, 3)).astype(np.uint8)
    c = np.array([1.0, 2.0, 3.0])
    xyz[:20] = c + rng.uniform(-0.1, 0.1, (20, 3))
    box = (np.linalg.inv(make_T(np.eye(3), c)), np.array([0.3, 0.3, 0.3]))   # (T_obj_world, half size)
    kept, kept_rgb = select_points(xyz, rgb, InitSettings(max_points=10_000), boxes={0: [box]})
    assert len(kept) <= 480 and np.all(np.linalg.norm(kept - c, axis=1) > 0.1)
    assert len(kept_rgb) == len(kept)
    small, _ = select_points(xyz, rgb, InitSettings(max_points=10))
    assert len(small) == 10 and all(any(np.array_equal(p, q) for q in xyz) for p in small)
