"""Traffic: parked and moving cars (rigid) and walking pedestrians (non-rigid,
limbs swing with time). Each actor's frame is the bottom centre of its box,
x forward (length l), y left (width w), z up (height h), as KITTI tracklets.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gsmap.synth import materials as M
from gsmap.synth.mesh import MeshBuilder, box, cylinder, transform
from gsmap.synth.road import Road


@dataclass
class Actor:
    label: str                    # KITTI class: Car, Van, Truck, Pedestrian
    size: tuple[float, float, float]   # (l, w, h)
    s0: float                     # arc length at t = 0
    d: float                      # lateral offset
    speed: float                  # m/s along its heading (0 = parked)
    reverse: bool                 # heading against the road direction
    param: int                    # first parameter row (colours)
    phase: float = 0.0            # gait phase (pedestrians)
    z: float = 0.0                # height of the surface it stands on (sidewalks are raised)
    local: MeshBuilder | None = None   # rest-pose mesh in the actor frame (rigid actors)

    @property
    def moving(self) -> bool:
        return self.speed != 0.0

    @property
    def is_person(self) -> bool:
        return self.label == "Pedestrian"

    def s_at(self, t: float) -> float:
        return self.s0 + (-1.0 if self.reverse else 1.0) * self.speed * t

    def positions(self, road: Road, times: np.ndarray) -> np.ndarray:
        """[F,2] ground positions at many times (vectorised)."""
        s = self.s0 + (-1.0 if self.reverse else 1.0) * self.speed * np.asarray(times, np.float64)
        return road.point(s, np.full(len(s), self.d))

    def pose(self, road: Road, t: float) -> np.ndarray:
        """[4,4] T_G_obj at time t (bottom centre of the box)."""
        return road.frame(self.s_at(t), self.d, self.z, reverse=self.reverse)

    def mesh(self, road: Road, t: float, instance: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """World-space (verts [V,3], tris [T,3], tex [V,3], mat [T], param [T]) at time t."""
        local = self.local if self.local is not None else pedestrian_mesh(self, t)
        T = self.pose(road, t)
        v = np.concatenate(local.verts)
        tris = np.concatenate(local.tris)
        return transform(T, v), tris, np.concatenate(local.tex), np.concatenate(local.mat), np.concatenate(local.param)


def car_mesh(size, param: int, truck: bool = False) -> MeshBuilder:
    """Body, cabin (glass with a painted roof), wheels and lights in the car frame."""
    l, w, h = size
    mb = MeshBuilder()
    I = np.eye(4)
    r = 0.33 if not truck else 0.48
    if truck:
        cab_l = 2.3
        mb.add(*box(I, (cab_l, w, h * 0.8 - r), (0.5 * l - 0.5 * cab_l, 0, r + 0.5 * (h * 0.8 - r))), M.PAINT, param)
        mb.add(*box(I, (cab_l * 0.6, w * 0.92, 0.7), (0.5 * l - 0.35 * cab_l + 0.02, 0, h * 0.62)), M.GLASS, param)
        cargo_l = l - cab_l - 0.3
        mb.add(*box(I, (cargo_l, w, h - r - 0.1), (-0.5 * l + 0.5 * cargo_l, 0, r + 0.1 + 0.5 * (h - r - 0.1))),
               M.PAINT, param + 1)
    else:
        z0, z1 = 0.22, 0.58 * h
        mb.add(*box(I, (l, w, z1 - z0), (0, 0, 0.5 * (z0 + z1))), M.PAINT, param)
        cl = 0.52 * l
        mb.add(*box(I, (cl, 0.9 * w, h - z1 - 0.05), (-0.06 * l, 0, 0.5 * (z1 + h - 0.05))), M.GLASS, param)
        mb.add(*box(I, (cl * 0.85, 0.88 * w, 0.05), (-0.06 * l, 0, h - 0.025)), M.PAINT, param)
        for sx, mat_light in ((0.5, 0), (-0.5, 1)):
            for sy in (-1, 1):
                mb.add(*box(I, (0.04, 0.22 * w, 0.1), (sx * (l - 0.03), sy * 0.34 * w, z1 - 0.12)),
                       M.LAMP, param + 1 + mat_light)
    for sx in (-1, 1):
        for sy in (-1, 1):
            x = sx * (0.5 * l - (0.8 if not truck else 1.2))
            mb.add(*cylinder(I, r, 0.24, sides=10, axis=1, centre=(x, sy * (0.5 * w - 0.12), r)), M.TYRE, param)
    return mb


def pedestrian_mesh(a: Actor, t: float) -> MeshBuilder:
    """Boxes for torso, head, arms and legs; legs and arms swing about hip and
    shoulder with the walking phase. Texture coordinates stay in the rest pose,
    so the clothes move with the limbs."""
    l, w, H = a.size
    stride = 1.4
    phase = a.phase + 2 * np.pi * (a.speed * t / stride)
    swing = np.deg2rad(24.0) * np.sin(phase)
    hip, shoulder = 0.50 * H, 0.80 * H
    mb = MeshBuilder()
    I = np.eye(4)
    shirt, trousers, skin = a.param, a.param + 1, a.param + 2

    def limb(pivot_z, length, width, y, angle, param, mat):
        # box hanging down from the pivot, rotated about the y axis by `angle`
        c, s = np.cos(angle), np.sin(angle)
        R = np.eye(4)
        R[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        P = np.eye(4)
        P[:3, 3] = (0, y, pivot_z)
        Pi = np.eye(4)
        Pi[:3, 3] = (0, -y, -pivot_z)
        T = P @ R @ Pi
        v, tr, tex = box(I, (width, width, length), (0, y, pivot_z - 0.5 * length))
        mb.add(transform(T, v), tr, tex, mat, param)

    limb(hip, hip, 0.14, 0.1, swing, trousers, M.CLOTH)
    limb(hip, hip, 0.14, -0.1, -swing, trousers, M.CLOTH)
    limb(shoulder, 0.36 * H, 0.09, 0.23, -0.8 * swing, shirt, M.CLOTH)
    limb(shoulder, 0.36 * H, 0.09, -0.23, 0.8 * swing, shirt, M.CLOTH)
    mb.add(*box(I, (0.22, 0.36, shoulder - hip + 0.06), (0, 0, 0.5 * (hip + shoulder) + 0.03)), M.CLOTH, shirt)
    mb.add(*box(I, (0.1, 0.1, 0.06), (0, 0, shoulder + 0.06)), M.SKIN, skin)
    mb.add(*box(I, (0.21, 0.18, 0.23), (0.01, 0, H - 0.115)), M.SKIN, skin)
    return mb
