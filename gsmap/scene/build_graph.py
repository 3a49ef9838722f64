"""Initial scene graph of a drive: which instances get their own node, the
points each node starts from, and the sky."""
from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsmap.geometry import invert_T
from gsmap.kitti.drive import Drive, Instance
from gsmap.scene.deformable import DeformableNode
from gsmap.scene.gaussians import GaussianSet, knn_scales
from gsmap.scene.graph import SceneGraph
from gsmap.scene.init_points import (INITIALISERS, Box, InitPoints, InitSettings, add_extra_points, colour_points,
                                     in_boxes, points_from_file, project, voxel_downsample)
from gsmap.scene.nodes import BackgroundNode
from gsmap.scene.rigid import RigidNode
from gsmap.scene.sky import SkyNode

log = logging.getLogger("gsmap.scene")


@dataclass(frozen=True)
class GraphSettings:
    init: str = "auto"                 # auto | lidar | triangulated | ply
    init_points: str | None = None     # point cloud file for init=ply/triangulated
    rigid_nodes: bool = True
    deformable_nodes: bool = True
    min_path: float = 1.0              # m: vehicles moving less stay in the background
    object_voxel: float = 0.05
    object_max_points: int = 6000
    sky_resolution: int = 64
    sh_degree: int = 3
    init_opacity: float = 0.1
    smpl_model: str | None = None      # SMPL-format .npz
    smpl_params: str | None = None     # folder of <instance_id>.npz body parameters


def dynamic_instances(drive: Drive, s: GraphSettings) -> tuple[list[Instance], list[Instance]]:
    """(rigid, non-rigid): moving vehicles (path > min_path) and people seen in >= 2 frames."""
    rigid, nonrigid = [], []
    for inst in drive.instances:
        if len(inst.T_world_obj) < 2:
            continue
        if inst.is_person:
            if s.deformable_nodes:
                nonrigid.append(inst)
        elif inst.path_length() > s.min_path and s.rigid_nodes:
            rigid.append(inst)
    return rigid, nonrigid


def boxes_by_frame(instances: list[Instance]) -> dict[int, list[Box]]:
    out: dict[int, list[Box]] = {}
    for inst in instances:
        half = np.asarray(inst.size, dtype=np.float64) / 2
        for f, T in inst.T_world_obj.items():
            out.setdefault(int(f), []).append((invert_T(T), half))
    return out


def box_visible(drive: Drive, inst: Instance, frame: int) -> bool:
    """Some corner of the box projects into the image in front of the camera."""
    if frame >= len(drive.frames):
        return False
    l, w, h = inst.size
    c = np.array([[sx * l / 2, sy * w / 2, sz * h / 2] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    T = inst.T_world_obj[frame]
    cw = c @ T[:3, :3].T + T[:3, 3]
    uv, z = project(drive.K, invert_T(drive.frames[frame].T_world_cam), cw)
    ok = (z > 0.3) & (uv[:, 0] >= -0.5) & (uv[:, 0] < drive.width) & (uv[:, 1] >= -0.5) & (uv[:, 1] < drive.height)
    return bool(ok.any())


def object_points(drive: Drive, inst: Instance, frame_ids: list[int], images: dict[int, np.ndarray],
                  s: GraphSettings, seed: int, scans: Mapping) -> tuple[np.ndarray, np.ndarray]:
    """LiDAR points inside the box accumulated over the training frames, in the
    box frame, coloured from the image of the frame they were scanned in; random
    points on the box surface if the LiDAR saw too little."""
    rng = np.random.default_rng(seed)
    half = np.asarray(inst.size, dtype=np.float64) / 2
    pts, cols = [], []
    for fi in frame_ids:
        if fi not in inst.T_world_obj or fi not in scans:
            continue
        scan = scans[fi]
        w = scan.xyz
        T_obj_world = invert_T(inst.T_world_obj[fi])
        # Only the scan points near the box (KD-tree of the scan, built once while it is cached).
        tree = scan.tree
        near = np.asarray(tree.query_ball_point(inst.T_world_obj[fi][:3, 3], float(np.linalg.norm(half)) + 0.2),
                          dtype=np.int64)
        if len(near) == 0:
            continue
        wn = w[near]
        m = in_boxes(wn, [(T_obj_world, half)], margin=0.1)
        if not m.any():
            continue
        rgb, seen, _ = colour_points(drive, [fi], wn[m], images, occlusion=False)
        p = wn[m] @ T_obj_world[:3, :3].T + T_obj_world[:3, 3]
        pts.append(p[seen])
        cols.append(rgb[seen])
    xyz = np.concatenate(pts) if pts else np.zeros((0, 3))
    rgb = np.concatenate(cols) if cols else np.zeros((0, 3))
    if len(xyz) > 0:
        # Voxelise while keeping a colour per voxel (nearest original point).
        from scipy.spatial import cKDTree

        vox = voxel_downsample(xyz, s.object_voxel)
        _, idx = cKDTree(xyz).query(vox, k=1)
        xyz, rgb = vox, rgb[idx]
    if len(xyz) > s.object_max_points:
        keep = rng.choice(len(xyz), s.object_max_points, replace=False)
        xyz, rgb = xyz[keep], rgb[keep]
    if scans:
        n_fill = max(0, 400 - len(xyz))
    else:
        # No LiDAR at all (a vision-only build): the box surface is all the geometry there is,
        # so sample it densely (one point per 15 x 15 cm) for the photometric loss to shape.
        area = 8 * (half[0] * half[1] + half[1] * half[2] + half[0] * half[2])
        n_fill = int(np.clip(area / 0.0225, 400, s.object_max_points))
    if n_fill:
        fill, fc = box_surface_points(drive, inst, frame_ids, images, n_fill, rng,
                                      fallback=rgb.mean(0) if len(rgb) else np.full(3, 0.5))
        xyz, rgb = np.concatenate([xyz, fill]), np.concatenate([rgb, fc])
    return xyz, rgb


def box_surface_points(drive: Drive, inst: Instance, frame_ids: list[int], images: dict[int, np.ndarray], n: int,
                       rng: np.random.Generator, fallback: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """n points on the faces of the instance's box (shrunk to 0.9, in the box frame)
    [n,3], each coloured [n,3] from the nearest training camera whose image it falls in
    and whose side of the face it lies on; `fallback` for points no camera sees
    (a grey box colours no better than a mean)."""
    half = np.asarray(inst.size, dtype=np.float64) / 2
    p = rng.uniform(-1, 1, (n, 3))
    ax = rng.integers(0, 3, n)
    sign = np.sign(p[np.arange(n), ax] + 1e-9)
    p[np.arange(n), ax] = sign
    xyz = p * half * 0.9
    normal = np.zeros((n, 3))
    normal[np.arange(n), ax] = sign
    rgb = np.tile(np.asarray(fallback, dtype=np.float64), (n, 1))
    best = np.full(n, np.inf)
    for fi in frame_ids:
        if fi not in inst.T_world_obj or fi not in images:
            continue
        T = inst.T_world_obj[fi]
        pw = xyz @ T[:3, :3].T + T[:3, 3]
        nw = normal @ T[:3, :3].T
        T_world_cam = drive.frames[fi].T_world_cam
        facing = ((T_world_cam[:3, 3] - pw) * nw).sum(1) > 0
        uv, z = project(drive.K, invert_T(T_world_cam), pw)
        ui, vi = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
        ok = facing & (z > 0.3) & (ui >= 0) & (ui < drive.width) & (vi >= 0) & (vi < drive.height) & (z < best)
        b = np.nonzero(ok)[0]
        if len(b):
            rgb[b] = images[fi][vi[b], ui[b]]
            best[b] = z[b]
    return xyz, rgb


def background_points(drive: Drive, frame_ids: list[int], s: GraphSettings, init_s: InitSettings,
                      boxes: dict[int, list[Box]], images: dict[int, np.ndarray],
                      sky: dict[int, np.ndarray] | None, scans: Mapping) -> InitPoints:
    mode = s.init
    if mode == "auto":
        mode = "ply" if s.init_points else ("lidar" if drive.has_lidar else "triangulated")
    if s.init_points and mode in ("ply", "triangulated"):
        pts = points_from_file(s.init_points, drive)
        pts = InitPoints(pts.xyz, pts.rgb, mode)
        if len(boxes):
            keep = ~in_boxes(pts.xyz, [b for bs in boxes.values() for b in bs], init_s.box_margin)
            pts = InitPoints(pts.xyz[keep], pts.rgb[keep], mode)
        if not pts.rgb.any() or np.allclose(pts.rgb, 0.5):
            rgb, seen, _ = colour_points(drive, frame_ids, pts.xyz, images)
            pts = InitPoints(pts.xyz, rgb, mode)
    else:
        if mode == "triangulated" and mode not in INITIALISERS:
            # LiDAR-free drives: triangulate the training frames with their known poses (issue 9).
            from gsmap.sfm.init import register

            register()
        fn = INITIALISERS.get(mode)
        if fn is None:
            from gsmap.errors import InputError

            raise InputError(f"no '{mode}' initialiser available for this drive", drive.root,
                             "pass a point cloud with --init-points (e.g. from `gsmap triangulate`)")
        pts = fn(drive, frame_ids, init_s, boxes, images, sky, scans=scans) if mode == "lidar" else \
            fn(drive, frame_ids, init_s, boxes, images, sky)
    if not drive.has_lidar and init_s.n_dense > 0 and images:
        pts = with_dense_stereo(drive, frame_ids, init_s, pts, images, sky, boxes)
    planes = {}
    if not drive.has_lidar and init_s.n_ground > 0:
        from gsmap.scene.ground_prior import fit_camera_planes

        planes = fit_camera_planes(drive, frame_ids, pts.xyz, init_s.seed)
        pts = with_ground_prior(drive, planes, frame_ids, init_s, pts, images, sky)
    if not drive.has_lidar:
        pts = InitPoints(pts.xyz, pts.rgb, pts.source, depth_prior=pts.xyz.copy())
    if planes:
        from gsmap.scene.ground_prior import over_the_road

        return add_extra_points(drive, frame_ids, init_s, pts, images, sky,
                                empty_space=lambda xyz: over_the_road(drive, planes, xyz))
    return add_extra_points(drive, frame_ids, init_s, pts, images, sky)


def with_dense_stereo(drive: Drive, frame_ids: list[int], init_s: InitSettings, pts: InitPoints,
                      images: dict[int, np.ndarray], sky: dict[int, np.ndarray] | None,
                      boxes: dict[int, list[Box]]) -> InitPoints:
    """pts plus plane-sweep stereo points of the training frames (gsmap.sfm.mvs): the
    measured surfaces between the sparse triangulated points, for a drive without LiDAR."""
    from gsmap.sfm.mvs import DenseStereoConfig, dense_stereo_points

    cfg = DenseStereoConfig(max_points=init_s.n_dense, seed=init_s.seed)
    xyz, rgb, stats = dense_stereo_points(drive, frame_ids, images, cfg, sky=sky, boxes=boxes,
                                          box_margin=init_s.box_margin)
    log.info("dense stereo: %d points from %d frames", stats["points"], stats["frames"])
    if not len(xyz):
        return pts
    return InitPoints(np.concatenate([pts.xyz, xyz]), np.concatenate([pts.rgb, rgb]), pts.source)


def with_ground_prior(drive: Drive, planes: dict, frame_ids: list[int], init_s: InitSettings, pts: InitPoints,
                      images: dict[int, np.ndarray], sky: dict[int, np.ndarray] | None) -> InitPoints:
    """pts plus road-plane points (gsmap.scene.ground_prior), coloured from the images;
    those no camera sees unoccluded, or that land on sky pixels, are dropped."""
    from gsmap.scene.ground_prior import ground_prior_points

    g = ground_prior_points(drive, planes, init_s.n_ground, init_s.seed)
    if not len(g):
        return pts
    rgb, seen, on_sky = colour_points(drive, frame_ids, g, images, sky, occlusion=True,
                                      zbuf_points=np.concatenate([pts.xyz, g]))
    keep = seen & ~on_sky
    return InitPoints(np.concatenate([pts.xyz, g[keep]]), np.concatenate([pts.rgb, rgb[keep]]), pts.source)


def init_graph(drive: Drive, frame_ids: list[int], s: GraphSettings, init_s: InitSettings,
               images: dict[int, np.ndarray], sky: dict[int, np.ndarray] | None, scene_extent: float) -> SceneGraph:
    """The initial graph: background, one node per dynamic instance, sky."""
    rigid_inst, person_inst = dynamic_instances(drive, s)
    boxes = boxes_by_frame(rigid_inst + person_inst)
    from gsmap.scene.init_points import world_scans

    scans = world_scans(drive, frame_ids) if drive.has_lidar else {}
    bgp = background_points(drive, frame_ids, s, init_s, boxes, images, sky, scans)
    scales = knn_scales(bgp.xyz, min_scale=0.01, max_scale=max(2.0, 0.02 * init_s.far_radius))
    # Sparse (random, far) points get big kNN scales; a Gaussian a few metres from a
    # camera must not cover the whole image (slow, and it smears): cap the scale at
    # 3% of the distance to the nearest training camera (~10 px at KITTI's focal/2).
    from scipy.spatial import cKDTree

    cams = np.array([drive.frames[i].T_world_cam[:3, 3] for i in frame_ids])
    dcam, _ = cKDTree(cams).query(bgp.xyz, k=1)
    scales = np.minimum(scales, np.maximum(0.03 * dcam, 0.01))
    bg = BackgroundNode(GaussianSet.from_points(bgp.xyz, bgp.rgb, sh_degree=s.sh_degree,
                                                init_opacity=s.init_opacity, scales=scales), scene_extent)
    dyn = []
    body = None
    if s.smpl_model:
        from gsmap.scene.smpl import load_body_model

        body = load_body_model(s.smpl_model)
    for k, inst in enumerate(rigid_inst + person_inst):
        fr = np.array(sorted(inst.T_world_obj), dtype=np.int64)
        T = np.array([inst.T_world_obj[int(f)] for f in fr])
        vis = np.array([box_visible(drive, inst, int(f)) for f in fr])
        label = "".join(ch for ch in inst.label.lower() if ch.isalnum())
        if inst.is_person and body is not None and s.smpl_params and (Path(s.smpl_params) / f"{inst.id}.npz").is_file():
            from gsmap.scene.smpl import make_smpl_node

            dyn.append(make_smpl_node(f"smpl_{label}_{inst.id}", body, Path(s.smpl_params) / f"{inst.id}.npz", inst,
                                      sh_degree=s.sh_degree, seed=k))
            continue
        xyz, rgb = object_points(drive, inst, frame_ids, images, s, seed=k, scans=scans)
        gs = GaussianSet.from_points(xyz, rgb, sh_degree=s.sh_degree, init_opacity=0.5,
                                     scales=knn_scales(xyz, min_scale=0.01, max_scale=0.3))
        if inst.is_person:
            dyn.append(DeformableNode(f"deformable_{label}_{inst.id}", gs, fr, T, vis, inst.size, inst.id, inst.label,
                                      seed=k))
        else:
            dyn.append(RigidNode(f"rigid_{label}_{inst.id}", gs, fr, T, vis, inst.size, inst.id, inst.label))
    sky_rgb = (0.6, 0.7, 0.85)
    if sky:
        # A running sum, not a list of every frame's sky pixels: images / sky may be
        # lazy mappings (gsmap.train.frame_store) over more frames than fit in memory.
        total, count = np.zeros(3), 0
        for i in (i for i in frame_ids if i in sky):
            m = sky[i]
            total += images[i][m].sum(0, dtype=np.float64)
            count += int(m.sum())
        if count:
            sky_rgb = tuple(float(x) for x in total / count)
    skynode = SkyNode.uniform(s.sky_resolution, sky_rgb)
    log.info("initial graph: %d background Gaussians (%s), %d dynamic nodes", len(bg.gaussians), bgp.source, len(dyn))
    graph = SceneGraph(bg, dyn, skynode)
    graph.init_source = bgp.source
    graph.depth_prior_points = bgp.depth_prior
    return graph
