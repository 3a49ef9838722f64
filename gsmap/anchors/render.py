"""RGB-D renders of a map's static scene (background + sky), as anchors and the
relocalizer's render-and-refine use them.

The map's Gaussians are loaded once per (map, frame) and kept as tensors on the
render device (a small cache), so repeated renders cost only the rasterizer.
Colour is composited over the sky as C = C_G + (1 - O_G) C_sky (design §9);
depth is the expected z-depth, +inf where the accumulated opacity is below a
threshold (no reliable surface there: sky, or outside the map).
"""
from __future__ import annotations

import threading
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch

DEFAULT_ALPHA_THRESHOLD = 0.5
_CACHE_SIZE = 2
_cache: "OrderedDict[tuple, dict[str, Any]]" = OrderedDict()
_lock = threading.Lock()


def _device(backend: str) -> tuple[str, torch.device]:
    if backend == "auto":
        backend = "cuda" if torch.cuda.is_available() else "cpu"
    return backend, torch.device("cuda" if backend == "cuda" else "cpu")


def _map_key(map_data) -> tuple:
    root = Path(map_data.root).resolve()
    try:
        st = (root / "map.json").stat()
        stamp = (st.st_mtime_ns, st.st_size)
    except OSError:  # an in-memory map: only this object
        stamp = ("id", id(map_data))
    return (str(root), stamp)


def _nodes(map_data) -> list:
    nodes = map_data.nodes
    return list(nodes.values()) if isinstance(nodes, dict) else list(nodes)


def sky_cubemap(map_data) -> torch.Tensor | None:
    """The sky node's cube map [6,R,R,3], or None if the map has no sky node."""
    for n in _nodes(map_data):
        if getattr(n, "type", None) == "sky":
            t = n.tensors.get("cubemap")
            return None if t is None else torch.as_tensor(t)
    return None


def _scene_tensors(map_data, frame: int | None, device: torch.device) -> dict[str, Any]:
    """Gaussians (and sky) of a map on `device`, cached."""
    from gsmap.io.map_store import load_gaussians
    from gsmap.render import Gaussians

    key = (*_map_key(map_data), frame, str(device))
    with _lock:
        if key in _cache:
            _cache.move_to_end(key)
            return _cache[key]
    with torch.no_grad():
        d = load_gaussians(map_data, frame=frame, static=frame is None)
        t = {k: torch.as_tensor(v).to(device=device, dtype=torch.float32) for k, v in d.items()
             if k in ("means", "quats", "scales", "opacities", "sh", "colors")}
        colors = t.get("sh", t.get("colors"))
        g = Gaussians(t["means"], t["quats"], t["scales"], t["opacities"].reshape(-1), colors)
        cube = sky_cubemap(map_data)
        entry = {"gaussians": g, "cubemap": None if cube is None else cube.to(device=device, dtype=torch.float32)}
    with _lock:
        _cache[key] = entry
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    return entry


def clear_cache() -> None:
    with _lock:
        _cache.clear()


def sky_colours(cubemap: torch.Tensor, K: np.ndarray, T_cam_world: np.ndarray, width: int, height: int) -> torch.Tensor:
    """Sky colour [H,W,3] of every pixel, with the trainer's own cube-map lookup
    (gsmap.scene.sky), so anchors show the sky exactly as training saw it."""
    from gsmap.scene.sky import pixel_directions, sample_cubemap

    dev = cubemap.device
    K_t = torch.as_tensor(np.asarray(K, np.float64), dtype=torch.float32, device=dev)
    R_world_cam = torch.as_tensor(np.asarray(T_cam_world, np.float64)[:3, :3].T, dtype=torch.float32)
    d = pixel_directions(K_t.cpu(), R_world_cam, int(width), int(height)).to(dev)
    return sample_cubemap(cubemap, d).reshape(int(height), int(width), -1).clamp(0.0, 1.0)


def render_static_rgbd(
    map_data,
    K: np.ndarray,
    T_cam_world: np.ndarray,
    width: int,
    height: int,
    *,
    with_dynamic_frame: int | None = None,
    alpha_threshold: float = DEFAULT_ALPHA_THRESHOLD,
    backend: str = "auto",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render a map from a camera.

    Args:
        map_data: a `gsmap.io.map_store.MapData` (load_map(map_dir)).
        K: [3,3] intrinsics (pixel centres at integers); T_cam_world: [4,4] world -> camera.
        with_dynamic_frame: None renders background + sky; a frame index adds the
            dynamic nodes at that frame's time.
    Returns:
        rgb [H,W,3] float32 in [0,1], depth [H,W] float32 z-depth (+inf where alpha <
        alpha_threshold), alpha [H,W] float32.
    """
    from gsmap.render import Camera, render_rgbd

    backend, device = _device(backend)
    scene = _scene_tensors(map_data, with_dynamic_frame, device)
    with torch.no_grad():
        cam = Camera(
            K=torch.as_tensor(np.asarray(K, np.float64), dtype=torch.float32, device=device),
            T_cam_world=torch.as_tensor(np.asarray(T_cam_world, np.float64), dtype=torch.float32, device=device),
            width=int(width), height=int(height),
        )
        out = render_rgbd(scene["gaussians"], cam, backend=backend)
        rgb, alpha = out.rgb, out.alpha
        if scene["cubemap"] is not None:
            rgb = rgb + (1.0 - alpha)[..., None] * sky_colours(scene["cubemap"], K, T_cam_world, width, height)
        depth = torch.where(alpha >= alpha_threshold, out.depth, torch.full_like(out.depth, float("inf")))
        rgb = rgb.clamp(0.0, 1.0)
    return (rgb.cpu().numpy().astype(np.float32), depth.cpu().numpy().astype(np.float32),
            alpha.cpu().numpy().astype(np.float32))
