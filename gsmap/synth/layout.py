"""Scene layout: the road and its cross-section, buildings, trees, poles, signs,
parked and moving traffic and pedestrians, all drawn from one seeded numpy
Generator. The static world becomes one `Mesh`; actors are meshed per time.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gsmap.synth import materials as M
from gsmap.synth.actors import Actor, car_mesh
from gsmap.synth.config import SynthConfig
from gsmap.synth.mesh import Mesh, MeshBuilder, blob, box, cylinder
from gsmap.synth.road import Road

IMU_HEIGHT = 0.93   # m; puts the Velodyne at 1.73 m and camera 2 at about 1.65 m with the KITTI calibration


@dataclass(frozen=True)
class Marking:
    d: float            # lateral centre (m)
    width: float
    dash: float         # 0 = solid
    gap: float
    yellow: bool = False


@dataclass
class Layout:
    cfg: SynthConfig
    road: Road
    kerb: float                  # |d| of the kerb line
    ego_d: float                 # lateral offset of the ego lane centre
    drive_length: float
    markings: list[Marking]
    zebras: list[float]          # s of zebra crossings
    static: Mesh
    params: np.ndarray           # [P,16] float32 material parameter rows
    actors: list[Actor]
    sun: np.ndarray              # [3] unit vector towards the sun (G frame)
    tex_seed: int
    ego_wobble: np.ndarray = field(default_factory=lambda: np.zeros(6))

    # ego motion: speed varies smoothly around cfg.speed_mps
    def ego_s(self, t: np.ndarray | float) -> np.ndarray:
        v0 = self.cfg.speed_mps
        a, P, ph = 0.06, 7.0 + 3.0 * self.ego_wobble[0], 2 * np.pi * self.ego_wobble[1]
        w = 2 * np.pi / P
        t = np.asarray(t, np.float64)
        return v0 * t - v0 * a / w * (np.cos(w * t + ph) - np.cos(ph))

    def T_G_imu(self, t: float) -> np.ndarray:
        """[4,4] IMU (oxts unit) pose in G at time t: x forward, y left, z up,
        with a small smooth lateral wander, roll and pitch."""
        wob = self.ego_wobble
        s = float(self.ego_s(t))
        d = self.ego_d + 0.12 * np.sin(0.7 * t + 6.0 * wob[2])
        T = self.road.frame(s, d, IMU_HEIGHT)
        roll = np.deg2rad(0.25) * np.sin(1.3 * t + 6.0 * wob[3])
        pitch = np.deg2rad(0.3) * np.sin(0.9 * t + 6.0 * wob[4])
        dyaw = np.deg2rad(0.4) * np.sin(0.5 * t + 6.0 * wob[5])
        cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(dyaw), np.sin(dyaw)
        Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        T[:3, :3] = T[:3, :3] @ Rz @ Ry @ Rx
        return T


class ParamTable:
    def __init__(self) -> None:
        self.rows: list[np.ndarray] = [np.zeros(M.PARAM_WIDTH, np.float32)]

    def add(self, *values: float) -> int:
        r = np.zeros(M.PARAM_WIDTH, np.float32)
        r[: len(values)] = values
        self.rows.append(r)
        return len(self.rows) - 1


_FACADE_COLOURS = np.array([
    [0.78, 0.72, 0.62], [0.85, 0.80, 0.70], [0.62, 0.35, 0.27], [0.70, 0.45, 0.32], [0.55, 0.56, 0.58],
    [0.86, 0.84, 0.78], [0.74, 0.66, 0.52], [0.52, 0.30, 0.24], [0.80, 0.76, 0.60], [0.66, 0.70, 0.74],
    [0.90, 0.86, 0.74], [0.60, 0.50, 0.42],
])
_CAR_COLOURS = np.array([
    [0.85, 0.85, 0.86], [0.08, 0.08, 0.09], [0.55, 0.56, 0.58], [0.60, 0.08, 0.07], [0.10, 0.20, 0.50],
    [0.30, 0.32, 0.34], [0.85, 0.80, 0.65], [0.15, 0.35, 0.20], [0.75, 0.55, 0.10], [0.40, 0.10, 0.30],
])
_CLOTH_COLOURS = np.array([
    [0.10, 0.12, 0.25], [0.70, 0.10, 0.10], [0.85, 0.85, 0.80], [0.15, 0.15, 0.15], [0.25, 0.45, 0.25],
    [0.55, 0.45, 0.30], [0.30, 0.30, 0.60], [0.80, 0.60, 0.20], [0.45, 0.45, 0.48],
])


def make_layout(cfg: SynthConfig) -> Layout:
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x5EED]))
    duration = cfg.frames / cfg.fps
    drive_length = cfg.speed_mps * duration * 1.1 + 5.0
    s_min, s_max = -90.0, drive_length + 230.0
    road = Road.make(rng, s_min - 5, s_max + 5, drive_length, cfg.min_curve_radius, cfg.max_curve_radius, cfg.bends)
    r0 = 0.5 * cfg.median_width
    lanes_outer = r0 + cfg.lanes_per_direction * cfg.lane_width
    kerb = lanes_outer + cfg.parking_width
    side_walk_outer = kerb + cfg.sidewalk_width
    ego_lane = cfg.lanes_per_direction // 2
    ego_d = -(r0 + (ego_lane + 0.5) * cfg.lane_width)
    extent = min(cfg.ground_extent, 0.7 * cfg.min_curve_radius)
    P = ParamTable()
    mb = MeshBuilder()

    markings = _markings(cfg, r0, lanes_outer)
    zebras = []
    if cfg.zebra_spacing > 0:
        zebras = sorted(rng.uniform(20.0, s_max - 20.0, size=max(1, int((s_max - s_min) / cfg.zebra_spacing))).tolist())
    _road_strip(mb, road, cfg, s_min, s_max, r0, kerb, side_walk_outer, extent)

    occupied: list[tuple[int, float, float]] = []   # (side, s_lo, s_hi) of roadside objects
    _buildings(mb, P, rng, road, cfg, s_min, s_max, side_walk_outer)
    _trees(mb, P, rng, road, cfg, s_min, s_max, kerb, occupied)
    _poles_and_signs(mb, P, rng, road, cfg, s_min, s_max, kerb, occupied)
    if cfg.kerb_height == 0.0:
        _guard_rails(mb, road, s_min, s_max, [r0 - 0.3, kerb + 0.4] if r0 > 0 else [kerb + 0.4])

    layout = Layout(
        cfg=cfg, road=road, kerb=kerb, ego_d=ego_d, drive_length=drive_length, markings=markings,
        zebras=zebras, static=Mesh.empty(), params=np.zeros((1, M.PARAM_WIDTH), np.float32), actors=[],
        sun=_sun(rng), tex_seed=int(rng.integers(0, 2**30)), ego_wobble=rng.uniform(0, 1, 6),
    )
    actors = _parked(P, rng, road, cfg, s_min, s_max, kerb)
    actors += _moving(P, rng, layout, cfg, r0, duration)
    actors += _pedestrians(P, rng, layout, cfg, kerb, duration)
    layout.static = mb.build()
    layout.params = np.stack(P.rows)
    layout.actors = actors
    return layout


def _sun(rng: np.random.Generator) -> np.ndarray:
    el, az = np.deg2rad(rng.uniform(30.0, 55.0)), rng.uniform(-np.pi, np.pi)
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def _markings(cfg: SynthConfig, r0: float, lanes_outer: float) -> list[Marking]:
    out: list[Marking] = []
    lw, n = cfg.lane_width, cfg.lanes_per_direction
    dash, gap = cfg.dash_length
    long_dash = dash > 4.0
    for side in (-1.0, 1.0):
        if r0 == 0.0 and side > 0:
            out.append(Marking(0.0, 0.12, 3.0, 6.0))
        elif r0 > 0.0:
            out.append(Marking(side * (r0 + 0.25), 0.15, 0.0, 0.0, yellow=False))
        for k in range(1, n):
            out.append(Marking(side * (r0 + k * lw), 0.13, dash, gap))
        out.append(Marking(side * (lanes_outer + 0.1), 0.15 if long_dash else 0.12, 0.0, 0.0))
    return out


def _road_strip(mb: MeshBuilder, road: Road, cfg: SynthConfig, s_min: float, s_max: float, r0: float,
                kerb: float, walk_outer: float, extent: float) -> None:
    """Carriageway, kerbs, sidewalks, median and verge as one strip along s."""
    kh = cfg.kerb_height
    half: list[tuple[float, float, int]] = []   # (|d|, z, material of the segment starting here), outwards
    if r0 > 0.0:
        half += [(0.0, kh, M.VERGE), (r0, kh, M.KERB), (r0, 0.0, M.ROAD)]
    else:
        half += [(0.0, 0.0, M.ROAD)]
    if kh > 0:
        half += [(kerb, 0.0, M.KERB), (kerb, kh, M.SIDEWALK if cfg.sidewalk_width > 0 else M.VERGE)]
    else:
        half += [(kerb, 0.0, M.VERGE)]
    if cfg.sidewalk_width > 0 and walk_outer < extent:
        half += [(walk_outer, kh, M.VERGE)]
    half += [(extent, kh, -1)]
    # full profile from -extent to +extent: mirror the half (segments keep their material)
    prof_d, prof_z, seg_mat = [], [], []
    for i in range(len(half) - 1, 0, -1):
        prof_d.append(-half[i][0])
        prof_z.append(half[i][1])
        seg_mat.append(half[i - 1][2])
    for i in range(len(half)):
        prof_d.append(half[i][0])
        prof_z.append(half[i][1])
        seg_mat.append(half[i][2])
    seg_mat = seg_mat[:-1]   # the outermost point starts no segment
    prof_d, prof_z = np.array(prof_d), np.array(prof_z)
    s = np.arange(s_min, s_max + 1e-9, 1.0)
    ns, nd = len(s), len(prof_d)
    xy = road.point(s[:, None], prof_d[None, :])                       # [ns, nd, 2]
    verts = np.concatenate([xy, np.broadcast_to(prof_z, (ns, nd))[..., None]], axis=2).reshape(-1, 3)
    tex = np.stack([np.repeat(s, nd), np.tile(prof_d, ns), np.tile(prof_z, ns)], axis=1)
    tris, mats = [], []
    for j, mat in enumerate(seg_mat):
        if prof_d[j] == prof_d[j + 1] and prof_z[j] == prof_z[j + 1]:
            continue
        a = np.arange(ns - 1) * nd + j
        tris += [np.stack([a, a + 1, a + nd + 1], 1), np.stack([a, a + nd + 1, a + nd], 1)]
        mats += [np.full(2 * len(a), mat, np.int32)]
    mb.add(verts, np.concatenate(tris), tex, np.concatenate(mats))


def _buildings(mb, P: ParamTable, rng, road: Road, cfg: SynthConfig, s_min, s_max, front: float) -> None:
    for side in (-1.0, 1.0):
        s = s_min + rng.uniform(0, 5)
        while s < s_max:
            length = rng.uniform(*cfg.building_length)
            if rng.uniform() < cfg.building_prob:
                depth = rng.uniform(8.0, 14.0)
                height = rng.uniform(*cfg.building_height)
                setback = rng.uniform(*cfg.building_setback)
                d = side * (front + setback + 0.5 * depth)
                sc = s + 0.5 * length
                T = road.frame(sc, d, 0.0)
                col = _FACADE_COLOURS[rng.integers(len(_FACADE_COLOURS))] * rng.uniform(0.85, 1.1, 3)
                style = float(rng.choice([0, 1, 2], p=[0.45, 0.35, 0.2]))
                floor_h = rng.uniform(2.8, 3.6)
                spacing = rng.uniform(1.8, 3.6)
                win_w = rng.uniform(0.35, 0.7) * spacing
                win_h = rng.uniform(0.4, 0.65) * floor_h
                tint = rng.uniform(0.05, 0.35, 3) * np.array([0.8, 0.9, 1.1])
                row = P.add(*np.clip(col, 0, 1), style, floor_h, spacing, win_w, win_h, *tint,
                            rng.uniform(0, 50), rng.uniform(0.2, 0.5), rng.uniform(0, 1), rng.integers(0, 1 << 20), height)
                mb.add(*box(T, (length, depth, height), (0, 0, 0.5 * height), facade_tex=True), M.FACADE, row)
                roof_row = P.add(*(rng.uniform(0.25, 0.45) * np.array([1.0, rng.uniform(0.8, 1.0), 0.9])))
                mb.add(*box(T, (length + 0.3, depth + 0.3, 0.3), (0, 0, height + 0.15)), M.ROOF, roof_row)
            s += length + rng.uniform(*cfg.building_gap)


def _trees(mb, P: ParamTable, rng, road: Road, cfg: SynthConfig, s_min, s_max, kerb, occupied) -> None:
    if cfg.tree_spacing <= 0:
        return
    for side in (-1.0, 1.0):
        s = s_min + rng.uniform(0, cfg.tree_spacing)
        while s < s_max:
            if rng.uniform() < cfg.tree_prob:
                d = side * (kerb + cfg.tree_offset + rng.uniform(0, cfg.tree_scatter))
                T = road.frame(s, d, cfg.kerb_height)
                trunk_h = rng.uniform(2.4, 3.4)
                trunk_r = rng.uniform(0.12, 0.22)
                mb.add(*cylinder(T, trunk_r, trunk_h, sides=8, centre=(0, 0, 0.5 * trunk_h), tex_T=np.eye(4)), M.BARK,
                       P.add(*(np.array([0.32, 0.24, 0.17]) * rng.uniform(0.7, 1.2))))
                leaf = P.add(*(np.array([0.20, 0.36, 0.12]) * rng.uniform(0.7, 1.3, 3)), rng.uniform(0, 1))
                r_max = cfg.tree_radius
                for _ in range(rng.integers(2, 5)):
                    r = rng.uniform(0.6, 1.0) * r_max
                    # canopy bottom above head height: pedestrians walk beneath
                    c = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), trunk_h + 1.05 * r + rng.uniform(0, 1.0)])
                    B = T.copy()
                    B[:3, 3] = T[:3, :3] @ c + T[:3, 3]
                    mb.add(*blob(B, (r, r * rng.uniform(0.8, 1.1), r * rng.uniform(0.7, 1.0)), 2, rng), M.FOLIAGE, leaf)
                occupied.append((side, s - 1.0, s + 1.0))
            s += cfg.tree_spacing * rng.uniform(0.8, 1.2)


def _poles_and_signs(mb, P: ParamTable, rng, road: Road, cfg: SynthConfig, s_min, s_max, kerb, occupied) -> None:
    metal = P.add(0.45, 0.46, 0.48)
    for side in (-1.0, 1.0):
        s = s_min + rng.uniform(0, cfg.pole_spacing)
        while s < s_max:
            d = side * (kerb + 0.4)
            T = road.frame(s, d, cfg.kerb_height)
            h = rng.uniform(6.5, 8.5)
            mb.add(*cylinder(T, 0.09, h, sides=8, centre=(0, 0, 0.5 * h), tex_T=np.eye(4)), M.METAL, metal)
            arm = 1.6
            mb.add(*box(T, (0.08, arm, 0.08), (0, -side * 0.5 * arm, h - 0.1), tex_T=np.eye(4)), M.METAL, metal)
            mb.add(*box(T, (0.3, 0.5, 0.15), (0, -side * arm, h - 0.2), tex_T=np.eye(4)), M.LAMP, P.add(0.9, 0.9, 0.8))
            if rng.uniform() < cfg.sign_prob:
                ss = s + rng.uniform(4.0, 8.0)
                Ts = road.frame(ss, side * (kerb + 0.5), cfg.kerb_height)
                sh = rng.uniform(2.2, 2.8)
                mb.add(*cylinder(Ts, 0.04, sh, sides=6, centre=(0, 0, 0.5 * sh), tex_T=np.eye(4)), M.METAL, metal)
                kind = float(rng.integers(0, 4))
                size = rng.uniform(0.6, 0.9)
                row = P.add(kind, rng.uniform(0, 1), rng.uniform(0, 1), sh + 0.5 * size, size)
                mb.add(*box(Ts, (0.04, size, size), (0.05, 0, sh + 0.5 * size)), M.SIGN, row)
            s += cfg.pole_spacing * rng.uniform(0.8, 1.2)


def _guard_rails(mb, road: Road, s_min, s_max, ds: list[float]) -> None:
    for d_abs in ds:
        for side in (-1.0, 1.0):
            for s in np.arange(s_min, s_max, 4.0):
                T = road.frame(s + 2.0, side * d_abs, 0.0)
                mb.add(*box(T, (4.02, 0.05, 0.32), (0, 0, 0.62), tex_T=np.eye(4)), M.METAL, 0)
                mb.add(*box(T, (0.12, 0.12, 0.75), (0, 0, 0.375), tex_T=np.eye(4)), M.METAL, 0)


def _car_params(P: ParamTable, rng, size) -> int:
    col = _CAR_COLOURS[rng.integers(len(_CAR_COLOURS))] * rng.uniform(0.9, 1.05)
    first = P.add(*np.clip(col, 0, 1), rng.uniform(0, 1), *size)
    P.add(0.95, 0.92, 0.8)      # front lights / truck cargo
    P.add(0.7, 0.05, 0.05)      # rear lights
    return first


def make_car(P: ParamTable, rng, label: str | None = None) -> tuple[str, tuple[float, float, float], MeshBuilder, int]:
    if label is None:
        label = "Van" if rng.uniform() < 0.12 else "Car"
    if label == "Truck":
        size = (rng.uniform(8.0, 12.0), rng.uniform(2.4, 2.55), rng.uniform(3.2, 3.8))
    elif label == "Van":
        size = (rng.uniform(4.8, 5.6), rng.uniform(1.9, 2.05), rng.uniform(1.9, 2.3))
    else:
        size = (rng.uniform(3.8, 4.8), rng.uniform(1.65, 1.85), rng.uniform(1.4, 1.6))
    param = _car_params(P, rng, size)
    mesh = car_mesh(size, param, truck=(label == "Truck"))
    if label == "Truck":
        P.rows[param + 1][:3] = rng.uniform(0.3, 0.9, 3)
    return label, size, mesh, param


def _parked(P: ParamTable, rng, road: Road, cfg: SynthConfig, s_min, s_max, kerb) -> list[Actor]:
    out: list[Actor] = []
    if cfg.parked_per_100m <= 0 or cfg.parking_width <= 0:
        return out
    d_abs = kerb - 0.5 * cfg.parking_width
    mean_gap = max(100.0 / cfg.parked_per_100m - 4.4, 0.5)
    for side in (-1.0, 1.0):
        s = s_min + 40.0 + rng.uniform(0, 5)
        while s < s_max - 40.0:
            label, size, mesh, param = make_car(P, rng)
            sc = s + 0.5 * size[0]
            out.append(Actor(label, size, sc, side * (d_abs + rng.uniform(-0.15, 0.15)), 0.0, side > 0, param,
                             local=mesh))
            s += size[0] + rng.exponential(mean_gap) + 0.8
    return out


def _moving(P: ParamTable, rng, lay: Layout, cfg: SynthConfig, r0: float, duration: float) -> list[Actor]:
    out: list[Actor] = []
    lanes = [(side, k) for side in (-1.0, 1.0) for k in range(cfg.lanes_per_direction)]
    ego_lane = cfg.lanes_per_direction // 2
    v_ego_max = cfg.speed_mps * 1.07
    lane_speed = {}
    for side, k in lanes:
        if side < 0 and k == ego_lane:
            lane_speed[(side, k)] = v_ego_max * rng.uniform(1.02, 1.2)
        elif side < 0:
            lane_speed[(side, k)] = cfg.speed_mps * rng.uniform(0.75, 1.35)
        else:
            lane_speed[(side, k)] = cfg.speed_mps * rng.uniform(0.8, 1.3)
    taken: dict[tuple, list[float]] = {ln: [] for ln in lanes}
    # the counts are per 6 s (60 frames) of driving: longer drives get more traffic
    n_cars = int(round(cfg.moving_cars * max(1.0, duration / 6.0)))
    tries = 0
    while len(out) < n_cars and tries < 50 * max(n_cars, 1):
        tries += 1
        side, k = lanes[rng.integers(len(lanes))]
        v = lane_speed[(side, k)]
        reverse = side > 0
        if side < 0 and k == ego_lane:
            # ahead of the ego car and faster: it never runs into us
            s0 = rng.uniform(14.0, 60.0)
        else:
            t_ref = rng.uniform(0.0, duration)
            s_ref = float(lay.ego_s(t_ref)) + rng.uniform(-50.0, 110.0)
            s0 = s_ref + (v * t_ref if reverse else -v * t_ref)
        if any(abs(s0 - o) < 14.0 for o in taken[(side, k)]):
            continue
        label = "Truck" if rng.uniform() < cfg.trucks_frac else None
        label, size, mesh, param = make_car(P, rng, label)
        taken[(side, k)].append(s0)
        d = side * (r0 + (k + 0.5) * cfg.lane_width) + rng.uniform(-0.2, 0.2)
        out.append(Actor(label, size, s0, d, v, reverse, param, local=mesh))
    return out


def _pedestrians(P: ParamTable, rng, lay: Layout, cfg: SynthConfig, kerb: float, duration: float) -> list[Actor]:
    out: list[Actor] = []
    if cfg.sidewalk_width < 2.0:
        return out
    # clear of tree trunks and poles near the kerb
    d_min = max(1.5, cfg.tree_offset + 0.6 if cfg.tree_spacing > 0 else 0.0)
    d_max = max(d_min, cfg.sidewalk_width - 0.45)
    for _ in range(int(round(cfg.pedestrians * max(1.0, duration / 6.0)))):
        side = rng.choice([-1.0, 1.0])
        d = side * (kerb + rng.uniform(d_min, d_max))
        speed = rng.uniform(1.1, 1.6)
        reverse = bool(rng.uniform() < 0.5)
        t_ref = rng.uniform(0.0, duration)
        s0 = float(lay.ego_s(t_ref)) + rng.uniform(-40.0, 70.0) + (speed * t_ref if reverse else -speed * t_ref)
        H = rng.uniform(1.6, 1.9)
        c = _CLOTH_COLOURS
        shirt = P.add(*(c[rng.integers(len(c))] * rng.uniform(0.85, 1.1)))
        P.add(*(c[rng.integers(len(c))] * rng.uniform(0.7, 1.0)))
        P.add(*(np.array([0.85, 0.65, 0.5]) * rng.uniform(0.5, 1.05)))
        out.append(Actor("Pedestrian", (0.95, 0.6, H), s0, d, speed, reverse, shirt, phase=rng.uniform(0, 2 * np.pi),
                         z=cfg.kerb_height))
    return out
