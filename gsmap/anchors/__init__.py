"""Anchor library: sparse RGB-D renders of a map with cached local features and
a global descriptor index (design §6-7). `bake_anchors` writes it,
`AnchorLibrary.load` reads it, `render_static_rgbd` renders a map's static scene.
"""
from gsmap.anchors.config import PRESETS, AnchorConfig

__all__ = ["AnchorConfig", "PRESETS", "bake_anchors", "AnchorLibrary", "render_static_rgbd", "select_anchors"]


def __getattr__(name):  # lazy: importing the package pulls in neither torch nor faiss
    if name == "bake_anchors":
        from gsmap.anchors.bake import bake_anchors

        return bake_anchors
    if name == "AnchorLibrary":
        from gsmap.anchors.store import AnchorLibrary

        return AnchorLibrary
    if name == "render_static_rgbd":
        from gsmap.anchors.render import render_static_rgbd

        return render_static_rgbd
    if name == "select_anchors":
        from gsmap.anchors.selection import select_anchors

        return select_anchors
    raise AttributeError(name)
