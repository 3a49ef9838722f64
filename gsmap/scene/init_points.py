"""Initial points for the background node, behind a registry so builds without
LiDAR can plug in triangulated points (issue 9): `register_initialiser(name, fn)`
with fn(drive, frame_ids, settings) -> InitPoints.

The LiDAR initialiser accumulates the training frames' scans in world
coordinates, removes what lies inside the boxes of instances that get their own
node, voxel-downsamples (open3d), and colours each point from the nearest
training image that sees it (z-buffer test). `add_extra_points` then adds
random points near the trajectory and on a far shell that some camera sees.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Callable

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import invert_T
from gsmap.kitti.drive import Drive


@dataclass
class InitPoints:
    xyz: np.ndarray      # [N,3] world
    rgb: np.ndarray      # [N,3] in [0,1]
    source: str          # "lidar" | "triangulated" | "ply"
    # Drives without LiDAR: the measured points (triangulated + road prior, no random
    # fill) whose depth supervises training in place of the LiDAR term.
    depth_prior: np.ndarray | None = None


@dataclass(frozen=True)
class InitSettings:
    voxel: float = 0.15             # m, open3d voxel size of the accumulated LiDAR
    max_range: float = 80.0         # m, LiDAR points farther than this are dropped
    max_points: int = 150_000       # after downsampling, random subset if more
    per_scan: int = 40_000          # random subset of each scan before accumulating
    box_margin: float = 0.25        # m, boxes are enlarged by this (floor raised instead)
    n_near: int = 20_000            # random extra points near the trajectory
    n_far: int = 10_000             # random extra points on a far shell
    far_radius: float = 250.0       # m
    n_ground: int = 60_000          # road-plane points for drives without LiDAR (gsmap.scene.ground_prior)
    n_dense: int = 60_000           # plane-sweep stereo points for drives without LiDAR (gsmap.sfm.mvs), 0 = none
    seed: int = 0


Box = tuple[np.ndarray, np.ndarray]    # (T_obj_world [4,4], half size [3])


def project(K: np.ndarray, T_cam_world: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points [N,3] -> (uv [N,2] pixel coordinates, z [N] camera depth)."""
    pc = xyz @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = pc[:, 2]
    zs = np.where(np.abs(z) < 1e-9, 1e-9, z)
    u = K[0, 0] * pc[:, 0] / zs + K[0, 2]
    v = K[1, 1] * pc[:, 1] / zs + K[1, 2]
    return np.stack([u, v], 1), z


def in_boxes(xyz: np.ndarray, boxes: list[Box], margin: float, floor: float = 0.15) -> np.ndarray:
    """[N] bool: inside any box (enlarged by margin; the floor raised by `floor`
    so the road under a car stays)."""
    hit = np.zeros(len(xyz), dtype=bool)
    tree = None
    if len(boxes) > 8 and len(xyz) > 20_000:
        # Many boxes over a big cloud: test only the points near each box.
        from scipy.spatial import cKDTree

        tree = cKDTree(xyz)
    for T_obj_world, half in boxes:
        lo = -half - margin
        lo[2] = -half[2] + floor
        hi = half + margin
        if tree is not None:
            R, t = T_obj_world[:3, :3], T_obj_world[:3, 3]
            idx = np.asarray(tree.query_ball_point(-R.T @ t, float(np.linalg.norm(np.maximum(abs(lo), hi)))), dtype=np.int64)
            if len(idx) == 0:
                continue
            p = xyz[idx] @ R.T + t
            hit[idx[np.all((p >= lo) & (p <= hi), axis=1)]] = True
            continue
        p = xyz @ T_obj_world[:3, :3].T + T_obj_world[:3, 3]
        hit |= np.all((p >= lo) & (p <= hi), axis=1)
    return hit


def colour_points(drive: Drive, frame_ids: list[int], xyz: np.ndarray, images: dict[int, np.ndarray],
                  sky: dict[int, np.ndarray] | None = None, occlusion: bool = True,
                  zbuf_points: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Colour each point from the closest training camera that sees it.

    Returns rgb [N,3], seen [N] bool, in_sky [N] bool (projected onto a sky
    pixel of the camera it was coloured from). Occlusion: a point is hidden if
    it lies behind the nearest point (of `zbuf_points`, default xyz) in its
    4x4-pixel cell by more than 10% + 0.3 m.
    """
    n = len(xyz)
    best = np.full(n, np.inf)
    rgb = np.full((n, 3), 0.5)
    in_sky = np.zeros(n, dtype=bool)
    W, H = drive.width, drive.height
    cell = 4
    gw, gh = (W + cell - 1) // cell, (H + cell - 1) // cell
    for fi in frame_ids:
        f = drive.frames[fi]
        Tcw = invert_T(f.T_world_cam)
        uv, z = project(drive.K, Tcw, xyz)
        ui = np.round(uv[:, 0]).astype(np.int64)
        vi = np.round(uv[:, 1]).astype(np.int64)
        ok = (z > 0.3) & (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
        if occlusion:
            zp = zbuf_points if zbuf_points is not None else xyz
            if zbuf_points is None:
                uvb, zb, okb, uib, vib = uv, z, ok, ui, vi
            else:
                uvb, zb = project(drive.K, Tcw, zp)
                uib = np.round(uvb[:, 0]).astype(np.int64)
                vib = np.round(uvb[:, 1]).astype(np.int64)
                okb = (zb > 0.3) & (uib >= 0) & (uib < W) & (vib >= 0) & (vib < H)
            zbuf = np.full(gw * gh, np.inf)
            cidx = (vib[okb] // cell) * gw + uib[okb] // cell
            np.minimum.at(zbuf, cidx, zb[okb])
            idx = np.nonzero(ok)[0]
            zmin = zbuf[(vi[idx] // cell) * gw + ui[idx] // cell]
            ok[idx[z[idx] > zmin * 1.1 + 0.3]] = False
        better = ok & (z < best)
        if not better.any():
            continue
        img = images[fi]
        b = np.nonzero(better)[0]
        rgb[b] = img[vi[b], ui[b]]
        best[b] = z[b]
        if sky is not None and fi in sky:
            in_sky[b] = sky[fi][vi[b], ui[b]]
    return rgb, np.isfinite(best), in_sky


def voxel_downsample(xyz: np.ndarray, voxel: float) -> np.ndarray:
    import open3d as o3d

    if len(xyz) == 0:
        return xyz
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, dtype=np.float64)))
    return np.asarray(pc.voxel_down_sample(voxel).points)


class WorldScan:
    """One frame's LiDAR scan in world coordinates: xyz [M,3], ranges [M] (sensor
    frame), and a KD-tree over xyz built on first use (object_points asks for it)."""

    def __init__(self, xyz: np.ndarray, ranges: np.ndarray):
        self.xyz, self.ranges = xyz, ranges
        self._tree = None

    @property
    def tree(self):
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.xyz)
        return self._tree


def world_scan(drive: Drive, fi: int) -> WorldScan:
    f = drive.frames[fi]
    p = drive.load_lidar(f)[:, :3].astype(np.float64)
    r = np.linalg.norm(p, axis=1)
    p = p[r > 1.5]
    return WorldScan(np.ascontiguousarray(p @ f.T_world_lidar[:3, :3].T + f.T_world_lidar[:3, 3]), r[r > 1.5])


# Scans kept decoded at once during the initialisation: drives up to this many
# frames read each scan once; longer ones re-read some (bounded memory: ~4 MB each).
SCAN_CACHE = 64


def world_scans(drive: Drive, frame_ids: list[int], capacity: int = SCAN_CACHE):
    """frame index -> WorldScan for the frames with LiDAR, read on demand (gsmap.lru)."""
    from gsmap.lru import LRUMapping

    keys = [fi for fi in frame_ids if drive.frames[fi].lidar_path is not None and drive.frames[fi].T_world_lidar is not None]
    return LRUMapping(keys, lambda fi: world_scan(drive, fi), capacity)


# Accumulated scan points beyond this are voxelised before more are added, so a
# long drive's initial cloud is bounded by the scene, not by the number of frames.
ACCUMULATE_MAX_POINTS = 4_000_000


def lidar_points(drive: Drive, frame_ids: list[int], settings: InitSettings, boxes_per_frame: dict[int, list[Box]],
                 images: dict[int, np.ndarray], sky: dict[int, np.ndarray] | None = None,
                 scans: Mapping | None = None) -> InitPoints:
    """Accumulated, box-cleaned, voxelised, coloured LiDAR of the training frames."""
    rng = np.random.default_rng(settings.seed)
    scans = world_scans(drive, frame_ids) if scans is None else scans
    chunks, n_acc = [], 0
    for fi in frame_ids:
        if fi not in scans:
            continue
        scan = scans[fi]
        w = scan.xyz[scan.ranges < settings.max_range]
        if len(w) > settings.per_scan:
            w = w[rng.choice(len(w), settings.per_scan, replace=False)]
        boxes = boxes_per_frame.get(fi, [])
        if boxes:
            w = w[~in_boxes(w, boxes, settings.box_margin)]
        chunks.append(w)
        n_acc += len(w)
        if n_acc > ACCUMULATE_MAX_POINTS:
            chunks = [voxel_downsample(np.concatenate(chunks), settings.voxel)]
            n_acc = len(chunks[0])
    if not chunks:
        raise InputError("no LiDAR scans in the training frames", drive.root, "use --init triangulated")
    xyz = voxel_downsample(np.concatenate(chunks), settings.voxel)
    # Anything in a moving object's box at ANY frame (smears of unsynchronised scans).
    all_boxes = [b for bs in boxes_per_frame.values() for b in bs]
    if all_boxes:
        xyz = xyz[~in_boxes(xyz, all_boxes, settings.box_margin)]
    rgb, seen, _ = colour_points(drive, frame_ids, xyz, images)
    xyz, rgb = xyz[seen], rgb[seen]
    if len(xyz) > settings.max_points:
        keep = rng.choice(len(xyz), settings.max_points, replace=False)
        xyz, rgb = xyz[keep], rgb[keep]
    return InitPoints(xyz, rgb, "lidar")


def add_extra_points(drive: Drive, frame_ids: list[int], settings: InitSettings, base: InitPoints,
                     images: dict[int, np.ndarray], sky: dict[int, np.ndarray] | None = None,
                     empty_space: Callable[[np.ndarray], np.ndarray] | None = None) -> InitPoints:
    """Random points near the trajectory (in front of random cameras, up to 60 m)
    and on a far shell, kept only where a training camera sees them and (if a
    sky mask exists) not on sky pixels, which the sky node owns; `empty_space`
    (points [N,3] -> [N] bool) marks space known to be free, left out."""
    rng = np.random.default_rng(settings.seed + 1)
    centres = np.array([drive.frames[i].T_world_cam[:3, 3] for i in frame_ids])
    parts = [base.xyz]
    cols = [base.rgb]
    if settings.n_near > 0:
        cam = rng.integers(0, len(frame_ids), settings.n_near * 2)
        # Camera frame (x right, y down, z forward): a wide, deep slab around the view.
        loc = np.stack([rng.uniform(-30, 30, len(cam)), rng.uniform(-15, 2.0, len(cam)),
                        rng.uniform(2, 60, len(cam))], 1)
        Ts = np.array([drive.frames[frame_ids[c]].T_world_cam for c in cam])
        near = np.einsum("nij,nj->ni", Ts[:, :3, :3], loc) + Ts[:, :3, 3]
        parts.append(near)
    if settings.n_far > 0:
        d = rng.normal(size=(settings.n_far * 4, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        far = centres.mean(0) + d * settings.far_radius * rng.uniform(0.8, 1.2, (len(d), 1))
        parts.append(far)
    extra = np.concatenate(parts[1:]) if len(parts) > 1 else np.zeros((0, 3))
    if len(extra) and empty_space is not None:
        extra = extra[~empty_space(extra)]
    if len(extra):
        rgb, seen, on_sky = colour_points(drive, frame_ids, extra, images, sky, occlusion=True, zbuf_points=base.xyz)
        keep = seen & ~on_sky
        # The extra points are only a fallback: cap them at the requested counts.
        idx = np.nonzero(keep)[0]
        cap = settings.n_near + settings.n_far
        if len(idx) > cap:
            idx = rng.choice(idx, cap, replace=False)
        parts = [base.xyz, extra[idx]]
        cols = [base.rgb, rgb[idx]]
    return InitPoints(np.concatenate(parts), np.concatenate(cols), base.source, base.depth_prior)


Initialiser = Callable[..., InitPoints]
INITIALISERS: dict[str, Initialiser] = {"lidar": lidar_points}


def register_initialiser(name: str, fn: Initialiser) -> None:
    """fn(drive, frame_ids, settings, boxes_per_frame, images, sky) -> InitPoints."""
    INITIALISERS[name] = fn


def points_from_file(path, drive: Drive) -> InitPoints:
    """A coloured point cloud file (PLY/PCD/XYZ via open3d) in world coordinates."""
    import open3d as o3d
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise InputError("initial point cloud not found", path)
    pc = o3d.io.read_point_cloud(str(path))
    xyz = np.asarray(pc.points)
    if len(xyz) == 0:
        raise InputError("no points in the initial point cloud", path)
    rgb = np.asarray(pc.colors) if pc.has_colors() else np.full((len(xyz), 3), 0.5)
    return InitPoints(xyz, rgb, "ply")
