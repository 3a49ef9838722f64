"""Triangle soup with per-vertex texture coordinates and per-triangle material,
material parameter row and instance id: what the ray caster and shader need.

Texture coordinates are attached to the surface (interpolated with the hit's
barycentric coordinates), so a moving object's texture moves with it and a
facade's window grid follows the facade.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class MeshBuilder:
    verts: list = field(default_factory=list)    # [n,3] arrays
    tex: list = field(default_factory=list)      # [n,3]
    tris: list = field(default_factory=list)     # [m,3] (global indices)
    mat: list = field(default_factory=list)      # [m]
    param: list = field(default_factory=list)    # [m]
    inst: list = field(default_factory=list)     # [m] (-1 = static scene)
    n: int = 0

    def add(self, v: np.ndarray, t: np.ndarray, tex: np.ndarray, material, param: int = 0,
            instance: int = -1) -> None:
        """Append vertices [n,3], triangles [m,3] (local indices), tex [n,3];
        material is one id or [m] ids."""
        v = np.asarray(v, np.float64).reshape(-1, 3)
        t = np.asarray(t, np.int64).reshape(-1, 3)
        self.verts.append(v)
        self.tex.append(np.asarray(tex, np.float64).reshape(-1, 3))
        self.tris.append(t + self.n)
        m = len(t)
        self.mat.append(np.broadcast_to(np.asarray(material, np.int32), (m,)).copy())
        self.param.append(np.full(m, param, np.int32))
        self.inst.append(np.full(m, instance, np.int32))
        self.n += len(v)

    def extend(self, other: "MeshBuilder") -> None:
        offset = 0
        for v, tex, t, m, p, i in zip(other.verts, other.tex, other.tris, other.mat, other.param, other.inst):
            self.verts.append(v)
            self.tex.append(tex)
            self.tris.append(t - offset + self.n)
            self.mat.append(m)
            self.param.append(p)
            self.inst.append(i)
            self.n += len(v)
            offset += len(v)

    def build(self) -> "Mesh":
        if not self.verts:
            return Mesh.empty()
        return Mesh(
            np.concatenate(self.verts).astype(np.float32),
            np.concatenate(self.tris).astype(np.uint32),
            np.concatenate(self.tex).astype(np.float32),
            np.concatenate(self.mat),
            np.concatenate(self.param),
            np.concatenate(self.inst),
        )


@dataclass(frozen=True)
class Mesh:
    verts: np.ndarray   # [V,3] float32
    tris: np.ndarray    # [T,3] uint32
    tex: np.ndarray     # [V,3] float32
    mat: np.ndarray     # [T] int32
    param: np.ndarray   # [T] int32
    inst: np.ndarray    # [T] int32

    @staticmethod
    def empty() -> "Mesh":
        return Mesh(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32), np.zeros((0, 3), np.float32),
                    np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros(0, np.int32))

    def __len__(self) -> int:
        return len(self.tris)


def transform(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]


_BOX_FACES = [  # (normal axis, sign, (u axis, v axis)) of the unit box [-.5,.5]^3
    (1, -1, (0, 2)), (0, 1, (1, 2)), (1, 1, (0, 2)), (0, -1, (1, 2)), (2, 1, (0, 1)), (2, -1, (0, 1)),
]


def box(T: np.ndarray, size, centre=(0.0, 0.0, 0.0), facade_tex: bool = False,
        tex_T: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axis-aligned box in frame T: [24,3] verts, [12,3] tris, [24,3] tex.

    facade_tex: tex = (u, z, face) with u running horizontally around the
    perimeter in metres (windows and bricks follow each wall); otherwise tex is
    the vertex position in the frame `tex_T` (default: the box's own frame T)."""
    size = np.asarray(size, np.float64)
    centre = np.asarray(centre, np.float64)
    verts, tris, tex = [], [], []
    perim = [0.0, size[0], size[0] + size[1], 2 * size[0] + size[1]]
    for fi, (ax, sgn, (ua, va)) in enumerate(_BOX_FACES):
        q = np.zeros((4, 3))
        q[:, ax] = 0.5 * sgn
        q[:, ua] = [-0.5, 0.5, 0.5, -0.5]
        q[:, va] = [-0.5, -0.5, 0.5, 0.5]
        local = q * size + centre
        verts.append(local)
        tris.append(np.array([[0, 1, 2], [0, 2, 3]]) + 4 * fi)
        if facade_tex:
            u = (q[:, ua] + 0.5) * size[ua] + (perim[fi] if fi < 4 else 0.0)
            v = local[:, 2]
            tex.append(np.stack([u, v, np.full(4, float(fi))], 1))
    local = np.concatenate(verts)
    world = transform(T, local)
    if facade_tex:
        tx = np.concatenate(tex)
    elif tex_T is None:
        tx = local
    else:
        tx = transform(np.linalg.inv(tex_T) @ T, local)
    return world, np.concatenate(tris), tx


def cylinder(T: np.ndarray, radius: float, height: float, sides: int = 8, axis: int = 2,
             centre=(0.0, 0.0, 0.0), tex_T: np.ndarray | None = None, caps: bool = True):
    """Cylinder along local `axis` from centre - h/2 to centre + h/2."""
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], 1)
    others = [i for i in range(3) if i != axis]
    lo = np.zeros((sides, 3))
    lo[:, others[0]], lo[:, others[1]] = ring[:, 0], ring[:, 1]
    hi = lo.copy()
    lo[:, axis] = -0.5 * height
    hi[:, axis] = 0.5 * height
    local = np.concatenate([lo, hi]) + np.asarray(centre)
    tris = []
    for i in range(sides):
        j = (i + 1) % sides
        tris += [[i, j, sides + j], [i, sides + j, sides + i]]
    if caps:
        c0 = np.asarray(centre, np.float64).copy()
        c1 = c0.copy()
        c0[axis] -= 0.5 * height
        c1[axis] += 0.5 * height
        local = np.concatenate([local, [c0, c1]])
        for i in range(sides):
            j = (i + 1) % sides
            tris += [[2 * sides, j, i], [2 * sides + 1, sides + i, sides + j]]
    world = transform(T, local)
    tx = local if tex_T is None else transform(np.linalg.inv(tex_T) @ T, local)
    return world, np.array(tris), tx


def _icosphere(subdiv: int) -> tuple[np.ndarray, np.ndarray]:
    t = (1.0 + 5 ** 0.5) / 2
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
         [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
         [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11],
         [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    verts = [np.array(p, float) / np.linalg.norm(p) for p in v]
    faces = f
    for _ in range(subdiv):
        cache: dict = {}
        new = []

        def mid(i, j):
            key = (min(i, j), max(i, j))
            if key not in cache:
                m = verts[i] + verts[j]
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        faces = new
    return np.array(verts), np.array(faces)


_ICO = {k: _icosphere(k) for k in (1, 2)}


def blob(T: np.ndarray, radii, subdiv: int, rng: np.random.Generator, bumpiness: float = 0.2):
    """A lumpy ellipsoid (foliage): icosphere with random smooth radial bumps."""
    v, f = _ICO[subdiv]
    k = rng.normal(size=(6, 3))
    k /= np.linalg.norm(k, axis=1, keepdims=True)
    bump = np.zeros(len(v))
    for kk in k:
        bump += np.maximum(v @ kk, 0.0) ** 3 * rng.uniform(-1, 1)
    bump += rng.uniform(-0.5, 0.5, len(v)) * 0.5
    local = v * np.asarray(radii) * (1.0 + bumpiness * bump)[:, None]
    return transform(T, local), f, transform(T, local)
