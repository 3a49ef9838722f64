"""Synthetic Gaussian scenes for tests and benchmarks (deterministic given a seed)."""

from __future__ import annotations

import math
from typing import Tuple

import torch

from .types import Camera, Gaussians

# KITTI raw camera 2 (2011_09_26), full resolution 1242 x 375
KITTI_K = ((721.5377, 0.0, 609.5593), (0.0, 721.5377, 172.854), (0.0, 0.0, 1.0))
KITTI_SIZE = (1242, 375)


def kitti_camera(width: int = 1242, height: int = 375, T_cam_world: torch.Tensor | None = None) -> Camera:
    """KITTI-like pinhole camera, intrinsics scaled to the requested size."""
    s = width / KITTI_SIZE[0]
    sy = height / KITTI_SIZE[1]
    K = torch.tensor(KITTI_K, dtype=torch.float32)
    K[0] *= s
    K[1] *= sy
    # keep pixel centres at integers: scaling maps centre c to (c + 0.5) * s - 0.5
    K[0, 2] = (KITTI_K[0][2] + 0.5) * s - 0.5
    K[1, 2] = (KITTI_K[1][2] + 0.5) * sy - 0.5
    T = torch.eye(4) if T_cam_world is None else T_cam_world
    return Camera(K=K, T_cam_world=T, width=width, height=height)


def _random_quats(n: int, g: torch.Generator) -> torch.Tensor:
    return torch.randn(n, 4, generator=g)


def driving_scene(n: int, seed: int = 0, sh_degree: int | None = None) -> Gaussians:
    """A driving-scene-like cloud seen from the origin (camera looking +z, y down), the
    kind of map a LiDAR-initialised 3DGS of a street holds: road surface (50%), two
    facades (33%), clutter such as poles, cars and vegetation (15%), and a few large
    Gaussians (2%: blobs of 0.1-0.3 m near and 0.5-2 m far), 5-80 m deep, denser near.
    Most Gaussians are small (median sigma 4 cm; surfaces flattened)."""
    g = torch.Generator().manual_seed(seed)
    u = lambda *s: torch.rand(*s, generator=g)  # noqa: E731
    nrm = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    n_road, n_fac, n_clut = int(0.50 * n), int(0.33 * n), int(0.15 * n)
    n_big = n - n_road - n_fac - n_clut
    z = lambda k: 5.0 + 75.0 * u(k) ** 1.6  # noqa: E731  denser near the car
    road = torch.stack([(u(n_road) - 0.5) * 20.0, 1.65 + 0.03 * nrm(n_road), z(n_road)], -1)
    side = torch.where(u(n_fac) < 0.5, -1.0, 1.0)
    fac = torch.stack([side * (7.0 + 4.0 * u(n_fac)), 1.65 - 9.0 * u(n_fac), z(n_fac)], -1)
    clut = torch.stack([(u(n_clut) - 0.5) * 16.0, 1.65 - 4.0 * u(n_clut), 5.0 + 75.0 * u(n_clut)], -1)
    nb1 = n_big // 2
    big_near = torch.stack([(u(nb1) - 0.5) * 20.0, 1.65 - 6.0 * u(nb1), z(nb1)], -1)
    nb2 = n_big - nb1
    big_far = torch.stack([(u(nb2) - 0.5) * 80.0, 1.0 - 15.0 * u(nb2), 40.0 + 40.0 * u(nb2)], -1)
    means = torch.cat([road, fac, clut, big_near, big_far])

    base = torch.exp(math.log(0.04) + 0.5 * nrm(n - n_big))
    big_s = torch.cat([0.1 + 0.2 * u(nb1), 0.5 + 1.5 * u(nb2)])
    s = torch.cat([base, big_s])[:, None] * torch.exp(0.3 * nrm(n, 3))
    s[:n_road, 1] *= 0.15  # flat road splats
    s[n_road:n_road + n_fac, 0] *= 0.15  # flat facade splats
    scales = s.clamp(1e-3, 5.0)
    quats = torch.zeros(n, 4)
    quats[:, 0] = 1.0
    quats = quats + 0.15 * nrm(n, 4)  # mostly aligned with the surfaces
    quats[n_road + n_fac:] = nrm(n - n_road - n_fac, 4)  # clutter and blobs: any orientation
    hi = u(n) < 0.6
    opac = torch.where(hi, 0.6 + 0.39 * u(n), 0.05 + 0.55 * u(n))
    if sh_degree is None:
        colors = u(n, 3)
    else:
        K = (sh_degree + 1) ** 2
        colors = 0.2 * nrm(n, K, 3)
        colors[:, 0] = (u(n, 3) - 0.5) / 0.28209479177387814
    perm = torch.randperm(n, generator=g)
    return Gaussians(means[perm], quats[perm], scales[perm], opac[perm], colors[perm])


def random_pose(seed: int, rot_deg: float = 8.0, trans: float = 0.3) -> torch.Tensor:
    """A generic T_cam_world near the identity."""
    g = torch.Generator().manual_seed(seed)
    w = torch.randn(3, generator=g)
    w = w / w.norm() * math.radians(rot_deg)
    th = w.norm()
    k = w / th
    Kx = torch.tensor([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    R = torch.eye(3) + math.sin(th) * Kx + (1 - math.cos(th)) * Kx @ Kx
    T = torch.eye(4)
    T[:3, :3] = R
    T[:3, 3] = trans * torch.randn(3, generator=g)
    return T


def edge_case_scene(seed: int = 0, width: int = 80, height: int = 56, sh_degree: int | None = None,
               dtype=torch.float32) -> Tuple[Gaussians, Camera]:
    """A small scene exercising the edge cases: ordinary Gaussians, some behind the camera,
    some partly off-screen, very thin ones, very large ones, a stack at nearly equal depth
    (opaque enough for early termination), and a few with opacity near 1 (alpha clamp)."""
    g = torch.Generator().manual_seed(seed)
    u = lambda *s: torch.rand(*s, generator=g, dtype=torch.float64)  # noqa: E731
    f = 70.0 * width / 80.0
    K = torch.tensor([[f, 0.0, width / 2 - 0.3], [0.0, f, height / 2 + 0.2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    T = random_pose(seed + 1, rot_deg=5.0, trans=0.2).to(torch.float64)
    T_wc = torch.linalg.inv(T)

    def from_cam(p):  # camera-frame points -> world
        return p @ T_wc[:3, :3].T + T_wc[:3, 3]

    def in_view(k, z0, z1):
        zz = z0 + (z1 - z0) * u(k)
        uu = (u(k) * 1.1 - 0.05) * width
        vv = (u(k) * 1.1 - 0.05) * height
        return torch.stack([(uu - K[0, 2]) / f * zz, (vv - K[1, 2]) / f * zz, zz], -1)

    parts, scales, opac = [], [], []
    n0 = 120
    parts.append(in_view(n0, 2.0, 15.0))
    scales.append(torch.exp(math.log(0.06) + 0.7 * torch.randn(n0, 3, generator=g, dtype=torch.float64)))
    opac.append(0.05 + 0.9 * u(n0))
    # behind the camera / on it
    nb = 10
    parts.append(torch.stack([u(nb) - 0.5, u(nb) - 0.5, -3.0 * u(nb) - 0.001], -1))
    scales.append(0.1 + 0.2 * u(nb, 3))
    opac.append(0.5 + 0.4 * u(nb))
    # partly off-screen: centre just outside the image, extent reaching in
    no = 12
    zz = 3.0 + 5.0 * u(no)
    side = torch.randint(0, 4, (no,), generator=g)
    uu = torch.where(side == 0, -3.0 - 4 * u(no), torch.where(side == 1, width + 3.0 + 4 * u(no), u(no) * width))
    vv = torch.where(side == 2, -3.0 - 4 * u(no), torch.where(side == 3, height + 3.0 + 4 * u(no), u(no) * height))
    vv = torch.where(side < 2, u(no) * height, vv)
    parts.append(torch.stack([(uu - K[0, 2]) / f * zz, (vv - K[1, 2]) / f * zz, zz], -1))
    scales.append((0.05 + 0.1 * u(no, 3)) * zz[:, None] / 4.0)
    opac.append(0.3 + 0.6 * u(no))
    # very thin (needles and sheets)
    nt = 12
    parts.append(in_view(nt, 3.0, 10.0))
    s = 0.002 + 0.003 * u(nt, 3)
    s[torch.arange(nt), torch.randint(0, 3, (nt,), generator=g)] = 0.4 + 0.4 * u(nt)
    scales.append(s)
    opac.append(0.4 + 0.5 * u(nt))
    # very large, faint
    nl = 4
    parts.append(in_view(nl, 4.0, 8.0))
    scales.append(2.0 + 4.0 * u(nl, 3))
    opac.append(0.05 + 0.15 * u(nl))
    # a stack at nearly equal depth, opaque: exercises ordering and early termination
    ns = 16
    c = in_view(1, 6.0, 6.0)
    parts.append(c + torch.stack([0.02 * torch.randn(ns, generator=g, dtype=torch.float64),
                                  0.02 * torch.randn(ns, generator=g, dtype=torch.float64),
                                  2e-4 * torch.randperm(ns, generator=g).to(torch.float64)], -1))  # gaps >> float32 ulp
    scales.append(0.25 + 0.05 * u(ns, 3))
    opac.append(0.85 + 0.1 * u(ns))
    # near-1 opacity (alpha clamp at 0.99)
    nh = 4
    parts.append(in_view(nh, 3.0, 6.0))
    scales.append(0.1 + 0.1 * u(nh, 3))
    opac.append(torch.full((nh,), 0.997, dtype=torch.float64))

    p_cam = torch.cat(parts)
    n = p_cam.shape[0]
    means = from_cam(p_cam)
    quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    colors = u(n, 3) if sh_degree is None else 0.3 * torch.randn(n, (sh_degree + 1) ** 2, 3, generator=g, dtype=torch.float64)
    gs = Gaussians(means.to(dtype), quats.to(dtype), torch.cat(scales).to(dtype), torch.cat(opac).to(dtype), colors.to(dtype))
    cam = Camera(K=K.to(dtype), T_cam_world=T.to(dtype), width=width, height=height, near=0.01, far=100.0)
    return gs, cam
