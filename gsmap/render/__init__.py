"""Differentiable 3D Gaussian Splatting rasterizer.

One API, three backends: ``cpu`` (numba tiles), ``cuda`` (gsplat adapter) and
``reference`` (dense torch, for tests).  See :func:`rasterize`.
"""

from .api import available_backends, rasterize, render_rgbd
from .types import Camera, Gaussians, Render

__all__ = ["Gaussians", "Camera", "Render", "rasterize", "render_rgbd", "available_backends"]
