"""Triangulated point maps from images with known poses (no LiDAR), and the
hloc-style `sfm` localization baseline (issue 9).

    from gsmap.sfm import TriangulateConfig, triangulate_drive, load_points, SfmSession
    points_dir = triangulate_drive("drive/", "points/", TriangulateConfig())
    xyz, rgb, err = load_points(points_dir)          # LiDAR-free initialisation
    result = SfmSession(points_dir).locate(image)     # same result dict as LocateSession
"""
from gsmap.sfm.config import PRESETS, TriangulateConfig
from gsmap.sfm.model import PointMap, load_point_map, load_points, read_reconstruction
from gsmap.sfm.triangulate import triangulate_drive


def __getattr__(name):
    if name == "SfmSession":   # lazy: pulls in the features registry
        from gsmap.sfm.baseline import SfmSession
        return SfmSession
    raise AttributeError(name)


__all__ = ["PRESETS", "TriangulateConfig", "triangulate_drive", "load_points", "load_point_map", "PointMap",
           "read_reconstruction", "SfmSession"]
