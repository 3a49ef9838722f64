"""The road centreline: a smooth planar curve parametrised by arc length s.

Generator frame G: x east, y north, z up (the frame the oxts Mercator
projection lives in, up to a shift). A point at arc length s and lateral
offset d (positive to the left of the driving direction) is
c(s) + d * n(s), n = (-sin heading, cos heading).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Road:
    s: np.ndarray         # [M] arc-length samples (m), uniform step
    xy: np.ndarray        # [M,2] centreline
    heading: np.ndarray   # [M] rad, 0 = east, counter-clockwise

    @staticmethod
    def make(rng: np.random.Generator, s_min: float, s_max: float, drive_length: float,
             min_radius: float, max_radius: float, n_bends: int, step: float = 0.25) -> "Road":
        """A road with `n_bends` smooth bends (cos^2 curvature windows) whose radii
        lie in [min_radius, max_radius]; the first bend sits inside the driven part
        so every drive has a curve and straights."""
        s = np.arange(s_min, s_max + step, step)
        kappa = np.zeros_like(s)
        for b in range(n_bends):
            centre = drive_length * (rng.uniform(0.3, 0.6) if b == 0 else rng.uniform(-0.2, 1.3))
            width = rng.uniform(25.0, 60.0)
            k = rng.choice([-1.0, 1.0]) / rng.uniform(min_radius, max_radius)
            w = np.clip(np.abs(s - centre) / width, 0.0, 1.0)
            kappa += k * np.cos(0.5 * np.pi * w) ** 2
        # overlapping bends must not bend tighter than the tightest allowed radius
        kappa = np.clip(kappa, -1.0 / min_radius, 1.0 / min_radius)
        heading0 = rng.uniform(-np.pi, np.pi)
        heading = heading0 + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * step)])
        i0 = int(np.argmin(np.abs(s)))
        heading = heading - heading[i0] + heading0
        dx = np.cos(heading)
        dy = np.sin(heading)
        x = np.concatenate([[0.0], np.cumsum(0.5 * (dx[1:] + dx[:-1]) * step)])
        y = np.concatenate([[0.0], np.cumsum(0.5 * (dy[1:] + dy[:-1]) * step)])
        xy = np.stack([x - x[i0], y - y[i0]], axis=1)
        return Road(s, xy, heading)

    def heading_at(self, s: np.ndarray | float) -> np.ndarray:
        return np.interp(s, self.s, self.heading)

    def point(self, s: np.ndarray | float, d: np.ndarray | float) -> np.ndarray:
        """[...,2] position at arc length s and lateral offset d."""
        s = np.asarray(s, dtype=np.float64)
        d = np.asarray(d, dtype=np.float64)
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        h = np.interp(s, self.s, self.heading)
        return np.stack([x - d * np.sin(h), y + d * np.cos(h)], axis=-1)

    def frame(self, s: float, d: float, z: float = 0.0, reverse: bool = False) -> np.ndarray:
        """[4,4] pose in G of a frame at (s, d, z): x along the road (or against it
        when `reverse`), y left, z up."""
        h = float(self.heading_at(s)) + (np.pi if reverse else 0.0)
        T = np.eye(4)
        T[:3, :3] = [[np.cos(h), -np.sin(h), 0.0], [np.sin(h), np.cos(h), 0.0], [0.0, 0.0, 1.0]]
        T[:2, 3] = self.point(s, d)
        T[2, 3] = z
        return T
