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
SKY_SKIP = 1.0 / 1024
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


def sky_colours(cubemap: torch.Tensor, K: np.ndarray, T_cam_world: np.ndarray, width: int, height: int,
                mask: torch.Tensor | None = None) -> torch.Tensor:
    """Sky colour of every pixel [H,W,3] (or only of the pixels in `mask` [H,W],
    zeros elsewhere), with the trainer's own cube-map lookup (gsmap.scene.sky),
    so anchors show the sky exactly as training saw it."""
    from gsmap.scene.sky import sample_cubemap

    dev = cubemap.device
    H, W = int(height), int(width)
    Kd = np.asarray(K, np.float64)
    R_world_cam = torch.as_tensor(np.asarray(T_cam_world, np.float64)[:3, :3].T, dtype=torch.float32, device=dev)
    out = torch.zeros(H * W, cubemap.shape[-1], device=dev)
    idx = torch.arange(H * W, device=dev) if mask is None else torch.nonzero(mask.reshape(-1)).reshape(-1)
    if len(idx) == 0:
        return out.reshape(H, W, -1)
    # the rays of gsmap.scene.sky.pixel_directions, for the selected pixels only
    u = (idx % W).to(torch.float32)
    v = (idx // W).to(torch.float32)
    rays = torch.stack([(u - float(Kd[0, 2])) / float(Kd[0, 0]), (v - float(Kd[1, 2])) / float(Kd[1, 1]),
                        torch.ones_like(u)], -1)
    out[idx] = sample_cubemap(cubemap, rays @ R_world_cam.T).clamp(0.0, 1.0)
    return out.reshape(H, W, -1)


def visible_subset(g, K: np.ndarray, T_cam_world: np.ndarray, width: int, height: int, near: float = 0.01):
    """The Gaussians whose footprint can touch the image (a conservative frustum
    cull: centre in front of the camera and within the image grown by 3.5 sigma
    of the largest axis, stretched by the off-axis perspective factor)."""
    from gsmap.render import Gaussians

    T = torch.as_tensor(np.asarray(T_cam_world, np.float64), dtype=torch.float32, device=g.means.device)
    p = g.means @ T[:3, :3].T + T[:3, 3]
    z = p[:, 2]
    zc = z.clamp_min(near)
    fx, fy, cx, cy = (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
    xn, yn = p[:, 0] / zc, p[:, 1] / zc
    stretch = torch.sqrt(1.0 + xn * xn + yn * yn)
    r = 3.5 * g.scales.max(dim=1).values * max(fx, fy) / zc * stretch + 2.0
    u, v = fx * xn + cx, fy * yn + cy
    keep = (z > near) & (u > -r) & (u < width - 1 + r) & (v > -r) & (v < height - 1 + r)
    if bool(keep.all()):
        return g
    i = torch.nonzero(keep).reshape(-1)
    return Gaussians(g.means[i], g.quats[i], g.scales[i], g.opacities[i], g.colors[i])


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
        g = visible_subset(scene["gaussians"], np.asarray(K, np.float64), T_cam_world, int(width), int(height))
        out = render_rgbd(g, cam, backend=backend)
        rgb, alpha = out.rgb, out.alpha
        if scene["cubemap"] is not None:
            # pixels the map covers show < 1/1024 of sky (under a PNG step): skip their lookup
            see_sky = alpha < 1.0 - SKY_SKIP
            rgb = rgb + (1.0 - alpha)[..., None] * sky_colours(scene["cubemap"], K, T_cam_world, width, height, see_sky)
        depth = torch.where(alpha >= alpha_threshold, out.depth, torch.full_like(out.depth, float("inf")))
        rgb = rgb.clamp(0.0, 1.0)
    return (rgb.cpu().numpy().astype(np.float32), depth.cpu().numpy().astype(np.float32),
            alpha.cpu().numpy().astype(np.float32))
