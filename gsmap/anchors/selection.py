"""Where anchors go: keyframes along the mapping trajectory plus viewpoint
augmentation off the driven path.

Keyframes: the first mapping frame, then every frame whose camera centre is at
least `spacing` metres of path length past the last keyframe, or whose heading
(gsmap.geometry.yaw_of) differs from the last keyframe's by at least `max_yaw`
degrees (so curves are covered as densely as straights are in distance); the
last frame closes the path when it lies more than half a spacing on.

Augmentation: each keyframe camera is moved `lateral` metres along its own x
axis (a neighbouring lane) and turned by `yaw` degrees about its own vertical
axis, in every combination. A positive yaw increases `yaw_of` (the camera's y
axis points down, so it is a right-handed turn about camera +y).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import make_T, yaw_of


@dataclass(frozen=True)
class AnchorPose:
    """One anchor to bake."""

    name: str                    # e.g. "f000012_l+1.5_y-10"
    T_world_cam: np.ndarray      # [4,4] camera-to-world
    source_frame: int            # drive frame index the keyframe came from
    lateral_m: float             # offset along the source camera's x axis
    yaw_deg: float               # heading offset relative to the source camera

    @property
    def centre(self) -> np.ndarray:
        return self.T_world_cam[:3, 3]


def _fmt(x: float) -> str:
    x = round(float(x), 3)
    if x == 0:
        x = 0.0  # no "-0"
    return f"{x:+g}"


def anchor_name(source_frame: int, lateral_m: float, yaw_deg: float) -> str:
    """Deterministic, filesystem-safe name: f<frame:06d>_l<lateral:+g>_y<yaw:+g>."""
    return f"f{int(source_frame):06d}_l{_fmt(lateral_m)}_y{_fmt(yaw_deg)}"


def wrap_angle(a: float) -> float:
    """Angle in radians wrapped to (-pi, pi]."""
    return float(math.atan2(math.sin(a), math.cos(a)))


def select_keyframes(T_world_cams: np.ndarray, spacing: float, max_yaw_deg: float) -> list[int]:
    """Indices into the trajectory [M,4,4] of the keyframes (see module doc)."""
    T = np.asarray(T_world_cams, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise InputError(f"trajectory must be [M,4,4], got {T.shape}")
    if len(T) == 0:
        return []
    if not spacing > 0:
        raise InputError(f"--spacing must be > 0 metres, got {spacing}")
    if not max_yaw_deg > 0:
        raise InputError(f"--max-yaw must be > 0 degrees, got {max_yaw_deg}")
    centres = T[:, :3, 3]
    step = np.r_[0.0, np.linalg.norm(np.diff(centres, axis=0), axis=1)]
    path = np.cumsum(step)
    yaws = np.array([yaw_of(t) for t in T])
    max_yaw = math.radians(max_yaw_deg)
    keys = [0]
    for i in range(1, len(T)):
        k = keys[-1]
        # tiny tolerance so frames exactly `spacing` apart count as far enough
        if path[i] - path[k] >= spacing - 1e-9 or abs(wrap_angle(yaws[i] - yaws[k])) >= max_yaw - 1e-12:
            keys.append(i)
    last = len(T) - 1
    if keys[-1] != last and path[last] - path[keys[-1]] > 0.5 * spacing:
        keys.append(last)
    return keys


def offset_pose(T_world_cam: np.ndarray, lateral_m: float, yaw_deg: float) -> np.ndarray:
    """The camera moved `lateral_m` along its x axis and turned `yaw_deg` about its y axis."""
    th = math.radians(yaw_deg)
    c, s = math.cos(th), math.sin(th)
    R_y = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    T_cam_aug = make_T(R_y, [lateral_m, 0.0, 0.0])
    return np.asarray(T_world_cam, dtype=np.float64) @ T_cam_aug


def select_anchors(
    T_world_cams: np.ndarray,
    frames: list[int],
    *,
    spacing: float,
    max_yaw_deg: float,
    lateral: tuple[float, ...] = (0.0,),
    yaw: tuple[float, ...] = (0.0,),
) -> list[AnchorPose]:
    """All anchors: keyframes x lateral offsets x yaw offsets, in trajectory order.

    Args:
        T_world_cams: [M,4,4] mapping trajectory (camera-to-world).
        frames: [M] drive frame index of each trajectory entry.
    """
    T = np.asarray(T_world_cams, dtype=np.float64)
    if len(frames) != len(T):
        raise InputError(f"trajectory has {len(T)} poses but {len(frames)} frame indices")
    lateral = tuple(dict.fromkeys(round(float(v), 3) for v in lateral)) or (0.0,)
    yaw = tuple(dict.fromkeys(round(float(v), 3) for v in yaw)) or (0.0,)
    if any(abs(v) >= 90 for v in yaw):
        raise InputError(f"--yaw offsets must lie within (-90, 90) degrees, got {yaw}")
    out: list[AnchorPose] = []
    for i in select_keyframes(T, spacing, max_yaw_deg):
        for lat in lateral:
            for y in yaw:
                out.append(AnchorPose(anchor_name(frames[i], lat, y), offset_pose(T[i], lat, y), int(frames[i]), lat, y))
    names = [a.name for a in out]
    if len(set(names)) != len(names):
        raise InputError("two trajectory entries share a source frame index; anchor names would collide")
    return out
