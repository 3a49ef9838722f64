"""A tiny synthetic drive written to disk for the build tests: a road with a
checker texture between two striped walls, a sky, and (optionally) a car
driving ahead. Images, LiDAR (.bin), sky/dynamic masks and GT depth EXRs are
ray-cast analytically, so the ground truth is exact."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gsmap.io.exr import write_depth_exr
from gsmap.io.images import write_mask, write_rgb
from gsmap.kitti.drive import Drive, Frame, Instance
from gsmap.train import PRESETS

R_WORLD_OBJ = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=np.float64)  # box x fwd, y left, z up in a y-down world
CAR_SIZE = (4.0, 1.8, 1.5)


def car_pose(f: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R_WORLD_OBJ
    T[:3, 3] = [1.6, 1.6 - CAR_SIZE[2] / 2, 9.0 + 1.5 * f]
    return T


def _cast(o: np.ndarray, d: np.ndarray, f: int, car: bool):
    """Rays o [3], d [N,3] -> (t [N], rgb [N,3], kind [N]: 0 sky, 1 static, 2 car)."""
    n = len(d)
    t = np.full(n, np.inf)
    rgb = np.zeros((n, 3))
    kind = np.zeros(n, dtype=np.int64)
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = (1.6 - o[1]) / d[:, 1]                       # ground y = 1.6
        ok = (tg > 0) & (tg < t)
        p = o + tg[:, None] * d
        chk = ((np.floor(p[:, 0]) + np.floor(p[:, 2])) % 2)[:, None]
        col = np.where(chk > 0, [0.25, 0.25, 0.28], [0.55, 0.52, 0.45])
        t, rgb, kind = np.where(ok, tg, t), np.where(ok[:, None], col, rgb), np.where(ok, 1, kind)
        for xw, base in ((-4.0, np.array([0.7, 0.3, 0.2])), (4.0, np.array([0.2, 0.5, 0.3]))):
            tw = (xw - o[0]) / d[:, 0]
            p = o + tw[:, None] * d
            ok = (tw > 0) & (tw < t) & (p[:, 1] > -4) & (p[:, 1] < 1.6)
            stripe = (0.5 + 0.5 * np.sin(p[:, 2] * 2.0) * np.cos(p[:, 1] * 1.5))[:, None]
            col = base * (0.5 + 0.5 * stripe)
            t, rgb, kind = np.where(ok, tw, t), np.where(ok[:, None], col, rgb), np.where(ok, 1, kind)
        if car:
            T = car_pose(f)
            R, c = T[:3, :3], T[:3, 3]
            oo = R.T @ (o - c)
            dd = d @ R                                      # directions in the box frame
            half = np.array(CAR_SIZE) / 2
            t0 = (-half - oo) / dd
            t1 = (half - oo) / dd
            tmin = np.nanmax(np.minimum(t0, t1), axis=1)
            tmax = np.nanmin(np.maximum(t0, t1), axis=1)
            ok = (tmax >= tmin) & (tmin > 0) & (tmin < t)
            p = oo + tmin[:, None] * dd
            col = np.stack([0.8 + 0.1 * np.sin(3 * p[:, 0]), 0.8 * np.ones(n) * (p[:, 2] > 0.2), 0.1 + 0 * p[:, 0]], 1)
            t, rgb, kind = np.where(ok, tmin, t), np.where(ok[:, None], col, rgb), np.where(ok, 2, kind)
    sky = kind == 0
    rgb[sky] = np.stack([0.45 + 0.1 * d[sky, 0] / np.linalg.norm(d[sky], axis=1), 0.6 * np.ones(sky.sum()),
                         0.9 * np.ones(sky.sum())], 1)
    return t, rgb, kind


def make_tiny_drive(root: Path, n_frames: int = 8, W: int = 80, H: int = 32, car: bool = True) -> Drive:
    root = Path(root)
    K = np.array([[40.0, 0, (W - 1) / 2], [0, 40.0, (H - 1) / 2], [0, 0, 1]])
    frames = []
    uu, vv = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu, dtype=float)], -1).reshape(-1, 3)
    az = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    el = np.linspace(-0.45, 0.1, 24)
    A, E = np.meshgrid(az, el)
    lid_dirs = np.stack([np.sin(A) * np.cos(E), -np.sin(E), np.cos(A) * np.cos(E)], -1).reshape(-1, 3)
    for f in range(n_frames):
        T = np.eye(4)
        T[2, 3] = 1.0 * f
        o = T[:3, 3]
        t, rgb, kind = _cast(o, rays, f, car)
        name = f"{f:010d}"
        img_p = root / "image_02" / "data" / f"{name}.png"
        write_rgb(img_p, rgb.reshape(H, W, 3))
        sky_p = root / "sky_mask_02" / "data" / f"{name}.png"
        write_mask(sky_p, (kind == 0).reshape(H, W))
        dyn_p = root / "dynamic_mask_02" / "data" / f"{name}.png"
        write_mask(dyn_p, (kind == 2).reshape(H, W))
        depth = np.where(kind == 0, np.inf, t).reshape(H, W).astype(np.float32)   # rays have z = 1: t is z-depth
        write_depth_exr(root / "gt" / "depth" / f"{name}.exr", depth)
        tl, _, kl = _cast(o, lid_dirs, f, car)
        hit = (kl > 0) & (tl < 60)
        pts = (lid_dirs[hit] * tl[hit, None]).astype(np.float32)       # LiDAR frame = camera frame here
        lid_p = root / "velodyne_points" / "data" / f"{name}.bin"
        lid_p.parent.mkdir(parents=True, exist_ok=True)
        np.concatenate([pts, np.ones((len(pts), 1), np.float32)], 1).tofile(lid_p)
        frames.append(Frame(f, name, 0.1 * f, img_p, T, lid_p, T.copy(), sky_p, dyn_p))
    inst = [Instance(1, "Car", CAR_SIZE, {f: car_pose(f) for f in range(n_frames)})] if car else []
    return Drive(root, "raw", K, W, H, frames, inst, gnss_origin=(49.0, 8.4, 110.0), gt_dir=root / "gt")


# The tiny build settings shared by the build tests (imported by name: a module
# called conftest would collide with the other test folders' conftest modules).
TINY = dict(iters=40, holdout=4, scale=1.0, res_schedule=((0.0, 2), (0.5, 1)), densify_start=10, densify_every=10,
            checkpoint_every=20, n_near=300, n_far=200, sky_resolution=8, previews=1, max_init_points=3000,
            sh_increase_every=10)


def tiny_config(**kw):
    return PRESETS["fast"].replace(**{**TINY, **kw})
