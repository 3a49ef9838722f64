"""Ray casting of the scene with open3d's RaycastingScene: camera images
(supersampled, Lambert-shaded, static shadows), z-depth, instance ids, sky
mask, and LiDAR scans. The static world is one BVH built once; the actors
(parked and moving) are re-meshed and re-built at each time.
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

import numpy as np
import open3d as o3d
import open3d.core as o3c

from gsmap.synth.actors import Actor
from gsmap.synth.layout import Layout
from gsmap.synth.mesh import Mesh, MeshBuilder
from gsmap.synth.textures import albedo, sky

F32 = np.float32
log = logging.getLogger("gsmap.synth")
_NO_HIT = np.uint32(0xFFFFFFFF)


def _rotate(d: np.ndarray, R: np.ndarray, out: np.ndarray) -> np.ndarray:
    """out[:] = d @ R.T for d [N,3] (three fused multiply-adds per row: several
    times faster than an OpenBLAS call on 3-wide rows, and no BLAS threads)."""
    R = R.astype(F32)
    for k in range(3):
        np.multiply(d[:, 0], R[k, 0], out=out[:, k])
        out[:, k] += d[:, 1] * R[k, 1]
        out[:, k] += d[:, 2] * R[k, 2]
    return out


def _scene(mesh: Mesh) -> o3d.t.geometry.RaycastingScene | None:
    if len(mesh) == 0:
        return None
    sc = o3d.t.geometry.RaycastingScene()
    sc.add_triangles(o3c.Tensor(np.ascontiguousarray(mesh.verts)), o3c.Tensor(np.ascontiguousarray(mesh.tris)))
    return sc


@dataclass
class Hits:
    """Nearest hits of N rays. Misses: t = inf, mesh_id = -1."""

    t: np.ndarray         # [N] ray parameter (for unit directions: distance)
    mesh_id: np.ndarray   # [N] 0 = static world, 1 = actors, -1 = miss
    prim: np.ndarray      # [N] triangle index in that mesh
    uv: np.ndarray        # [N,2] barycentric coordinates
    normal: np.ndarray    # [N,3] geometric normal (world)


def actor_mesh(layout: Layout, actors: list[tuple[int, Actor]], t: float) -> Mesh:
    """Triangles of the given (instance id, actor) pairs at time t, inst = id."""
    mb = MeshBuilder()
    for inst, a in actors:
        v, tris, tex, mat, prm = a.mesh(layout.road, t, inst)
        mb.add(v, tris, tex, mat, 0, inst)
        mb.param[-1] = prm
    return mb.build()


@dataclass
class ActorScene:
    """Actor triangles at one time and their BVH (None when there are none)."""

    mesh: Mesh
    scene: o3d.t.geometry.RaycastingScene | None

    @staticmethod
    def of(mesh: Mesh) -> "ActorScene":
        return ActorScene(mesh, _scene(mesh))


class Caster:
    """The static world BVH (built once) plus shadow casters; the actors of a
    time come in as an `ActorScene`, so several frames can render at once."""

    def __init__(self, layout: Layout, params: np.ndarray | None = None, static_scene=None):
        self.layout = layout
        self.params = layout.params if params is None else params
        self.static = layout.static
        self.static_scene = static_scene if static_scene is not None else _scene(self.static)
        self.shadow_casters = None   # parked cars: static, so their shadows belong to the static scene

    def set_shadow_casters(self, mesh: Mesh) -> None:
        self.shadow_casters = _scene(mesh)

    def cast(self, rays: np.ndarray, actors: ActorScene) -> Hits:
        r = o3c.Tensor(np.ascontiguousarray(rays, dtype=F32))
        a = self.static_scene.cast_rays(r)
        t = a["t_hit"].numpy()
        prim = a["primitive_ids"].numpy().astype(np.int64)
        uv = a["primitive_uvs"].numpy()
        nrm = a["primitive_normals"].numpy()
        mesh_id = np.where(np.isfinite(t), 0, -1).astype(np.int8)
        if actors.scene is not None:
            b = actors.scene.cast_rays(r)
            tb = b["t_hit"].numpy()
            k = np.nonzero(tb < t)[0]
            if len(k):
                t[k] = tb[k]
                mesh_id[k] = 1
                prim[k] = b["primitive_ids"].numpy()[k]
                uv[k] = b["primitive_uvs"].numpy()[k]
                nrm[k] = b["primitive_normals"].numpy()[k]
        return Hits(t, mesh_id, prim, uv, nrm)

    def occluded(self, rays: np.ndarray) -> np.ndarray:
        """[N] bool: does the ray hit the static world or a shadow caster?"""
        r = o3c.Tensor(np.ascontiguousarray(rays, dtype=F32))
        occ = self.static_scene.test_occlusions(r).numpy().astype(bool)
        if self.shadow_casters is not None:
            occ |= self.shadow_casters.test_occlusions(r).numpy().astype(bool)
        return occ

    def instances(self, h: Hits, idx: np.ndarray, actors: ActorScene) -> np.ndarray:
        """[n] instance id of hits idx (-1 = static world)."""
        inst = np.full(len(idx), -1, np.int32)
        on_actor = np.nonzero(h.mesh_id[idx] == 1)[0]
        inst[on_actor] = actors.mesh.inst[h.prim[idx[on_actor]]]
        return inst

    def attributes(self, h: Hits, idx: np.ndarray, actors: ActorScene):
        """For hits idx: material [n], parameter row index [n], tex [n,3], instance [n]."""
        mat = np.empty(len(idx), np.int32)
        inst = np.empty(len(idx), np.int32)
        prm_row = np.empty(len(idx), np.int32)
        tex = np.empty((len(idx), 3), F32)
        mid = h.mesh_id[idx]
        for k, mesh in enumerate((self.static, actors.mesh)):
            sel = slice(None) if k == 0 and not (mid != 0).any() else np.nonzero(mid == k)[0]
            ii = idx[sel]
            if len(ii) == 0:
                continue
            p = h.prim[ii]
            tri = mesh.tris[p]
            uv = h.uv[ii]
            u, v = uv[:, 0:1], uv[:, 1:2]
            t0 = mesh.tex[tri[:, 0]]
            tex[sel] = t0 + u * (mesh.tex[tri[:, 1]] - t0) + v * (mesh.tex[tri[:, 2]] - t0)
            mat[sel] = mesh.mat[p]
            inst[sel] = mesh.inst[p]
            prm_row[sel] = mesh.param[p]
        return mat, prm_row, tex, inst


@dataclass
class CameraRender:
    rgb: np.ndarray        # [H,W,3] float32 in [0,1]
    depth: np.ndarray      # [H,W] float32 z-depth, +inf = sky
    instance: np.ndarray   # [H,W] int32, -1 = static scene or sky
    sky: np.ndarray        # [H,W] bool


def _shade(caster: Caster, h: Hits, idx: np.ndarray, origin: np.ndarray, dirs: np.ndarray, fp: np.ndarray,
           shadows: bool, actors: ActorScene) -> tuple[np.ndarray, np.ndarray]:
    """Lambert-shaded colour [n,3] of hits idx, and their surface key [n]
    (material, parameter row, instance: equal keys = same surface)."""
    lay = caster.layout
    d = dirs[idx]
    pos = origin[None, :] + d * h.t[idx, None]
    mat, rows, tex, inst = caster.attributes(h, idx, actors)
    alb = albedo(mat, rows, caster.params, tex, pos, fp, lay)
    n = h.normal[idx]
    flip = np.einsum("ij,ij->i", n, d) > 0
    n[flip] *= -1
    sun = lay.sun.astype(F32)
    lam = np.maximum(n[:, 0] * sun[0] + n[:, 1] * sun[1] + n[:, 2] * sun[2], 0.0)
    if shadows:
        lit = np.nonzero(lam > 0)[0]
        rays = np.empty((len(lit), 6), F32)
        rays[:, :3] = pos[lit] + 0.03 * n[lit]
        rays[:, 3:] = sun
        lam[lit[caster.occluded(rays)]] = 0.0
    light = (0.42 + 0.14 * n[:, 2]) + 0.62 * lam
    key = (rows.astype(np.int64) * 64 + mat) * 65536 + inst + 1
    return alb * (light[:, None] * np.array([1.0, 0.98, 0.94], F32)), key


_RAY_CACHE: dict = {}
_RAY_LOCK = threading.Lock()


def _camera_rays(K: np.ndarray, width: int, height: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame ray directions (z = 1, so t is z-depth) of n^2 sub-pixel
    samples per pixel followed by one ray per pixel centre: [(n^2+1) H W, 3],
    and their norms [(n^2+1) H W]."""
    key = (tuple(np.round(K.ravel(), 9)), width, height, n)
    with _RAY_LOCK:
        if key not in _RAY_CACHE:
            _RAY_CACHE.clear()
            _RAY_CACHE[key] = _make_camera_rays(K, width, height, n)
        return _RAY_CACHE[key]


def _make_camera_rays(K: np.ndarray, width: int, height: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    offs = (np.arange(n) + 0.5) / n - 0.5
    vv, uu = np.meshgrid(np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64), indexing="ij")
    pix = [np.stack([uu + du, vv + dv], -1) for dv in offs for du in offs] + [np.stack([uu, vv], -1)]
    pix = np.stack(pix, 0).reshape(-1, 2)
    d = np.concatenate([pix, np.ones((len(pix), 1))], 1) @ np.linalg.inv(K).T
    return d.astype(F32), np.linalg.norm(d, axis=1).astype(F32)


def _colour(caster: Caster, actors: ActorScene, rays: np.ndarray, norm: np.ndarray, pix_angle: float,
            shadows: bool) -> tuple[np.ndarray, Hits, np.ndarray]:
    """Cast rays [n,6] (camera directions with norms `norm` [n]) and shade them:
    [n,3] colour (sky where nothing is hit), the hits, and [n] surface keys (-1 = sky)."""
    h = caster.cast(rays, actors)
    dirs = rays[:, 3:]
    fin = np.isfinite(h.t)
    hit = np.nonzero(fin)[0]
    miss = np.nonzero(~fin)[0]
    col = np.empty((len(rays), 3), F32)
    key = np.full(len(rays), -1, np.int64)
    if len(hit):
        dist = h.t[hit] * norm[hit]
        cos = np.abs(np.einsum("ij,ij->i", dirs[hit], h.normal[hit])) / norm[hit]
        # the footprint of a pixel on the surface: texture detail finer than it is filtered out
        fp = (FOOTPRINT * pix_angle) * dist / np.maximum(cos, 0.15)
        col[hit], key[hit] = _shade(caster, h, hit, rays[0, :3], dirs, fp.astype(F32), shadows, actors)
    if len(miss):
        col[miss] = sky(dirs[miss] / norm[miss, None], caster.layout.sun, caster.layout.tex_seed, pix_angle)
    return col, h, key


FOOTPRINT = 0.5      # pixel footprint used for texture band-limiting, in pixels
EDGE_CONTRAST = 0.08  # colour step (max channel) between neighbours that calls for supersampling


def _needs_supersampling(col: np.ndarray, h: Hits, mat_key: np.ndarray, dirs: np.ndarray, width: int,
                         height: int) -> np.ndarray:
    """[H*W] bool: pixels on a geometric edge (another surface, a crease, or a
    depth jump off the plane of the neighbour) or a texture edge (colour step)
    next to a 4-neighbour."""
    key = mat_key.reshape(height, width)
    t = h.t.reshape(height, width)
    n = h.normal.reshape(height, width, 3)
    r = dirs.reshape(height, width, 3)
    c = col.reshape(height, width, 3)
    edge = np.zeros((height, width), bool)
    for sa, sb in (((slice(None), slice(0, -1)), (slice(None), slice(1, None))),
                   ((slice(0, -1), slice(None)), (slice(1, None), slice(None)))):
        na = n[sa]
        crease = np.einsum("ijk,ijk->ij", na, n[sb]) < 0.98
        # depth the neighbour's ray would have on this pixel's plane (grazing ground is no edge)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            t_pred = t[sa] * np.einsum("ijk,ijk->ij", na, r[sa]) / np.einsum("ijk,ijk->ij", na, r[sb])
            jump = ~(np.abs(t_pred - t[sb]) <= 0.01 * t[sb])
        dc = np.abs(c[sa] - c[sb])
        step = (dc[..., 0] > EDGE_CONTRAST) | (dc[..., 1] > EDGE_CONTRAST) | (dc[..., 2] > EDGE_CONTRAST)
        both = np.isfinite(t[sa]) & np.isfinite(t[sb])       # sky next to sky is no edge; sky next to a hit is (key)
        e = (key[sa] != key[sb]) | ((crease | jump) & both) | step
        edge[sa] |= e
        edge[sb] |= e
    return edge.ravel()


def render_camera(caster: Caster, actors: ActorScene, T_G_cam: np.ndarray, K: np.ndarray, width: int, height: int,
                  supersample: int = 2, shadows: bool = True, adaptive: bool = True) -> CameraRender:
    """Render one image. Depth, instance and sky come from the ray through the
    pixel centre (integer pixel coordinates, as KITTI's K assumes). Colour is
    the mean of supersample^2 rays per pixel; with `adaptive`, only where the
    centre samples show an edge (another surface, a depth jump, a crease or a
    colour step to a neighbour) and the centre sample elsewhere, where the
    band-limited textures are smooth at the pixel scale anyway."""
    n = supersample
    d_cam, norm = _camera_rays(K, width, height, n)
    R = T_G_cam[:3, :3].astype(F32)
    c = T_G_cam[:3, 3].astype(F32)
    hw = width * height
    n_sub = n * n * hw
    pix_angle = 1.0 / float(K[0, 0])

    def rays_of(idx):
        d = d_cam[idx]
        r = np.empty((len(d), 6), F32)
        r[:, :3] = c
        _rotate(d, R, r[:, 3:])
        return r

    if adaptive and n > 1:
        ctr = slice(n_sub, n_sub + hw)
        rays_c = rays_of(ctr)
        col_c, h, key = _colour(caster, actors, rays_c, norm[ctr], pix_angle, shadows)
        edge = np.nonzero(_needs_supersampling(col_c, h, key, rays_c[:, 3:], width, height))[0]
        log.debug("supersampled %.0f%% of the pixels", 100.0 * len(edge) / hw)
        rgb = col_c
        if len(edge):
            sub = (np.arange(n * n)[:, None] * hw + edge[None, :]).ravel()
            col_s, _, _ = _colour(caster, actors, rays_of(sub), norm[sub], pix_angle, shadows)
            rgb = col_c.copy()
            rgb[edge] = col_s.reshape(n * n, len(edge), 3).mean(0)
        rgb = rgb.reshape(height, width, 3)
    else:
        col, h_all, _ = _colour(caster, actors, rays_of(slice(None)), norm, pix_angle, shadows)
        rgb = col[:n_sub].reshape(n * n, height, width, 3).mean(0)
        h = Hits(h_all.t[n_sub:], h_all.mesh_id[n_sub:], h_all.prim[n_sub:], h_all.uv[n_sub:], h_all.normal[n_sub:])
    depth = h.t.reshape(height, width).astype(F32)
    inst = np.full(hw, -1, np.int32)
    chit = np.nonzero(np.isfinite(h.t))[0]
    if len(chit):
        inst[chit] = caster.instances(h, chit, actors)
    return CameraRender(np.clip(rgb, 0, 1).astype(F32), depth, inst.reshape(height, width), ~np.isfinite(depth))


def lidar_directions(beams: int, azimuth_steps: int) -> np.ndarray:
    """[beams * steps, 3] unit directions in the Velodyne frame (x forward, y left,
    z up): elevations from +2.0 to -24.8 degrees (HDL-64E), azimuth sweeping
    from behind, counter-clockwise seen from above... as the sensor spins."""
    el = np.deg2rad(np.linspace(2.0, -24.8, beams))
    az = np.pi - 2 * np.pi * (np.arange(azimuth_steps) + 0.5) / azimuth_steps
    E, A = np.meshgrid(el, az, indexing="ij")
    return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)


@dataclass
class LidarScan:
    points: np.ndarray     # [M,4] float32 x, y, z, reflectance in the Velodyne frame
    instance: np.ndarray   # [M] int32 instance id hit, -1 = static scene


def render_lidar(caster: Caster, actors: ActorScene, T_G_velo: np.ndarray, dirs_velo: np.ndarray,
                 max_range: float) -> LidarScan:
    """One scan, all beams at the frame's time (a motion-compensated scan)."""
    R, c = T_G_velo[:3, :3], T_G_velo[:3, 3]
    rays = np.empty((len(dirs_velo), 6), F32)
    rays[:, :3] = c
    _rotate(dirs_velo.astype(F32), R, rays[:, 3:])
    dirs = rays[:, 3:]
    h = caster.cast(rays, actors)
    keep = np.nonzero((h.t < max_range) & (h.t > 0.5))[0]
    pos = c[None, :].astype(F32) + dirs[keep] * h.t[keep, None]
    mat, rows, tex, inst = caster.attributes(h, keep, actors)
    fp = (h.t[keep] * 0.003).astype(F32)
    alb = albedo(mat, rows, caster.params, tex, pos, fp, caster.layout)
    lum = 0.3 * alb[:, 0] + 0.59 * alb[:, 1] + 0.11 * alb[:, 2]
    refl = np.clip(0.05 + 0.85 * lum ** 0.8 * np.exp(-h.t[keep] / 150.0), 0.0, 1.0)
    p_velo = dirs_velo[keep] * h.t[keep, None]
    pts = np.concatenate([p_velo, refl[:, None]], 1).astype(F32)
    return LidarScan(pts, inst)
