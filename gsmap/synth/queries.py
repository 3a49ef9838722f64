"""The query set: camera poses off the mapping path (lateral offsets, yaw
offsets, times between mapping frames), some with different traffic and some
with an exposure change, for evaluating relocalization."""
from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from gsmap.synth.actors import Actor
from gsmap.synth.layout import Layout, ParamTable, make_car


@dataclass
class QuerySpec:
    name: str
    time: float
    T_G_cam: np.ndarray        # [4,4]
    lateral_m: float
    yaw_deg: float
    traffic: bool              # parked/moving cars moved, removed or added
    exposure_gain: float | None
    gamma: float | None


def query_specs(layout: Layout, times: np.ndarray, T_imu_cam: np.ndarray, rng: np.random.Generator) -> list[QuerySpec]:
    cfg = layout.cfg
    n = cfg.queries if cfg.queries > 0 else max(2, cfg.frames // 3)
    out = []
    for k in range(n):
        if len(times) > 1:
            f = int(rng.integers(0, len(times) - 1))
            t = float(times[f] + rng.uniform(0.0, 1.0) * (times[f + 1] - times[f]))
        else:
            t = float(times[0] + rng.uniform(-0.05, 0.05))
        lat = float(rng.uniform(-cfg.query_max_lateral, cfg.query_max_lateral))
        yaw = float(rng.uniform(-cfg.query_max_yaw_deg, cfg.query_max_yaw_deg))
        T = layout.T_G_imu(t)
        left = T[:3, 1].copy()
        left[2] = 0.0
        left /= np.linalg.norm(left)
        T[:3, 3] += lat * left
        a = np.deg2rad(yaw)
        Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        T[:3, :3] = Rz @ T[:3, :3]
        traffic = bool(rng.uniform() < cfg.query_traffic_frac)
        exposure = bool(rng.uniform() < cfg.query_exposure_frac)
        gain = gamma = None
        if exposure:
            gain = float(rng.uniform(0.55, 0.8) if rng.uniform() < 0.5 else rng.uniform(1.25, 1.6))
            gamma = float(rng.uniform(0.85, 1.15))
        out.append(QuerySpec(f"q{k:04d}", t, T @ T_imu_cam, lat, yaw, traffic, gain, gamma))
    return out


def varied_traffic(layout: Layout, actors: list[tuple[int, Actor]], q: QuerySpec,
                   rng: np.random.Generator) -> tuple[list[tuple[int, Actor]], np.ndarray]:
    """Another traffic situation at the query: some cars removed, some parked
    cars shifted, a few cars added near the camera (never on top of it).
    Returns (actors, parameter table extended with the new cars' rows)."""
    P = ParamTable()
    P.rows = [r for r in layout.params]
    cam_s = _nearest_s(layout, q.T_G_cam[:2, 3])
    out: list[tuple[int, Actor]] = []
    for inst, a in actors:
        if a.label == "Pedestrian":
            out.append((inst, a))
            continue
        if rng.uniform() < 0.3:
            continue
        if not a.moving and rng.uniform() < 0.3:
            a = copy.copy(a)
            a.s0 += float(rng.normal(0.0, 1.2))
        out.append((inst, a))
    cfg = layout.cfg
    next_id = 1 + max([i for i, _ in actors], default=-1)
    for _ in range(4):
        label, size, mesh, param = make_car(P, rng)
        if cfg.parked_per_100m > 0 and rng.uniform() < 0.6:
            side = float(rng.choice([-1.0, 1.0]))
            d = side * (layout.kerb - 0.5 * cfg.parking_width)
            s0 = cam_s + rng.uniform(5.0, 40.0)
            new = Actor(label, size, s0, d, 0.0, side > 0, param, local=mesh)
        else:
            side = float(rng.choice([-1.0, 1.0]))
            k = int(rng.integers(cfg.lanes_per_direction))
            d = side * (0.5 * cfg.median_width + (k + 0.5) * cfg.lane_width)
            s_at_q = cam_s + rng.uniform(10.0, 60.0)
            v = cfg.speed_mps * rng.uniform(0.8, 1.2)
            s0 = s_at_q + (v * q.time if side > 0 else -v * q.time)
            new = Actor(label, size, s0, d, v, side > 0, param, local=mesh)
        if _overlaps(layout, new, [a for _, a in out], q.time):
            continue
        out.append((next_id, new))
        next_id += 1
    return out, np.stack(P.rows)


def _nearest_s(layout: Layout, xy: np.ndarray) -> float:
    i = int(np.argmin(np.sum((layout.road.xy - xy[None]) ** 2, axis=1)))
    return float(layout.road.s[i])


def _overlaps(layout: Layout, new: Actor, others: list[Actor], t: float) -> bool:
    s = new.s_at(t)
    for o in others:
        if abs(o.d - new.d) < 0.5 * (o.size[1] + new.size[1]) + 0.3 and \
                abs(o.s_at(t) - s) < 0.5 * (o.size[0] + new.size[0]) + 1.0:
            return True
    return False
