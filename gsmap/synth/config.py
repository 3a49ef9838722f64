"""SynthConfig and the three presets that mirror the paper's scenes."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from gsmap.config import Config


@dataclass(frozen=True)
class SynthConfig(Config):
    """Everything a synthetic drive depends on (with the seed it is reproducible)."""

    preset: str = "town"               # a label (the name of the preset the values came from)
    frames: int = 60
    scale: float = 0.5                 # image = round(1242 s) x round(375 s)
    seed: int = 0
    fps: float = 10.0
    speed_mps: float = 10.0            # ego speed (about 1 m per frame at 10 Hz)
    # road cross-section (metres)
    lanes_per_direction: int = 1
    lane_width: float = 3.5
    median_width: float = 0.0
    parking_width: float = 2.5         # parking lane (or hard shoulder) on both sides
    kerb_height: float = 0.12
    sidewalk_width: float = 3.5
    ground_extent: float = 150.0       # the ground ends here (beyond: sky)
    min_curve_radius: float = 80.0
    max_curve_radius: float = 160.0
    bends: int = 2
    # roadside
    building_prob: float = 0.92
    building_setback: tuple[float, float] = (0.5, 2.0)
    building_length: tuple[float, float] = (8.0, 22.0)
    building_height: tuple[float, float] = (7.0, 22.0)
    building_gap: tuple[float, float] = (0.0, 3.0)
    tree_spacing: float = 30.0         # 0 = no trees
    tree_prob: float = 0.5
    tree_offset: float = 1.0           # from the kerb outwards
    tree_scatter: float = 0.0          # extra random outward offset (trees in a verge)
    tree_radius: float = 1.8           # largest foliage blob radius
    pole_spacing: float = 28.0
    sign_prob: float = 0.5
    zebra_spacing: float = 140.0       # metres between zebra crossings (0 = none)
    dash_length: tuple[float, float] = (3.0, 6.0)   # lane divider dash and gap
    # traffic
    parked_per_100m: float = 9.0       # per side
    moving_cars: int = 6
    trucks_frac: float = 0.0
    pedestrians: int = 8
    # sensors
    supersample: int = 2               # rays per pixel side (anti-aliasing)
    adaptive_aa: bool = True           # supersample only pixels on edges (same picture to ~40 dB, 1.7x faster)
    lidar_beams: int = 64
    lidar_azimuth_steps: int = 2000    # at scale 1; scaled with `scale`
    lidar_max_range: float = 120.0
    shadows: bool = True
    threads: int = 2                   # frames rendered at once (numpy and the writers run in parallel)
    # texture
    texture_contrast: float = 1.0
    # query set
    queries: int = 0                   # 0 = frames // 3 (at least 2)
    query_max_lateral: float = 1.5     # metres
    query_max_yaw_deg: float = 10.0
    query_traffic_frac: float = 0.35   # share of queries with different traffic
    query_exposure_frac: float = 0.35  # share of queries with an exposure change


_TOWN = SynthConfig()

_BOULEVARD = dataclasses.replace(
    _TOWN, preset="boulevard", lanes_per_direction=2, lane_width=3.4, median_width=2.0, parking_width=2.4,
    sidewalk_width=4.5, building_prob=0.45, building_setback=(6.0, 14.0), building_height=(6.0, 15.0),
    building_gap=(4.0, 18.0), tree_spacing=9.0, tree_prob=0.95, tree_offset=1.2, tree_radius=2.8, pole_spacing=36.0,
    zebra_spacing=0.0,
    sign_prob=0.3, parked_per_100m=4.0, moving_cars=10, pedestrians=6, min_curve_radius=120.0,
    max_curve_radius=250.0,
)

_HIGHWAY = dataclasses.replace(
    _TOWN, preset="highway", lanes_per_direction=3, lane_width=3.75, median_width=3.0, parking_width=2.5,
    kerb_height=0.0, sidewalk_width=0.0, building_prob=0.12, building_setback=(25.0, 45.0),
    building_length=(15.0, 40.0), building_height=(5.0, 12.0), building_gap=(20.0, 60.0),
    tree_spacing=22.0, tree_prob=0.45, tree_offset=8.0, tree_scatter=6.0, tree_radius=2.8, pole_spacing=45.0,
    sign_prob=0.25, zebra_spacing=0.0, dash_length=(6.0, 12.0),
    parked_per_100m=0.0, moving_cars=28, trucks_frac=0.2, pedestrians=0, speed_mps=12.0,
    min_curve_radius=300.0, max_curve_radius=600.0, texture_contrast=0.7,
)

PRESETS: dict[str, SynthConfig] = {"town": _TOWN, "boulevard": _BOULEVARD, "highway": _HIGHWAY}
