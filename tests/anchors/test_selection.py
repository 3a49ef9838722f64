"""Anchor placement: spacing, heading rule, augmentation offsets, names."""
import math

import numpy as np
import pytest

from gsmap.anchors.selection import anchor_name, offset_pose, select_anchors, select_keyframes
from gsmap.errors import InputError
from gsmap.geometry import make_T, yaw_of


def _R_yaw(th):
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def straight(n, step=1.0):
    return np.stack([make_T(np.eye(3), [0, 0, i * step]) for i in range(n)])


def test_spacing_on_a_straight():
    T = straight(21, 1.0)  # 20 m
    assert select_keyframes(T, spacing=5.0, max_yaw_deg=30) == [0, 5, 10, 15, 20]
    assert select_keyframes(T, spacing=3.0, max_yaw_deg=30) == [0, 3, 6, 9, 12, 15, 18, 20]  # last closes the path
    assert select_keyframes(T, spacing=0.5, max_yaw_deg=30) == list(range(21))


def test_last_frame_not_added_when_close():
    T = straight(12, 1.0)  # keys 0,5,10 ; frame 11 is 1 m past 10 (< spacing/2 = 2.5)
    assert select_keyframes(T, spacing=5.0, max_yaw_deg=30) == [0, 5, 10]


def test_heading_change_forces_keyframes_while_turning_in_place():
    # turning on the spot: no distance, 5 degrees per frame
    T = np.stack([make_T(_R_yaw(math.radians(5 * i)), [0, 0, 0]) for i in range(13)])
    keys = select_keyframes(T, spacing=100.0, max_yaw_deg=15.0)
    assert keys == [0, 3, 6, 9, 12]
    yaws = np.degrees([yaw_of(T[k]) for k in keys])
    assert np.all(np.abs(np.diff(yaws)) <= 15.0 + 1e-9)


def test_heading_wraps_around_pi():
    T = np.stack([make_T(_R_yaw(math.radians(a)), [0, 0, 0]) for a in (175, 179, -178, -175)])
    # 175 -> -175 is 10 degrees, not 350
    assert select_keyframes(T, spacing=100.0, max_yaw_deg=20.0) == [0]


def test_offset_pose_moves_along_camera_x_and_turns_heading():
    T0 = make_T(_R_yaw(math.radians(30)), [1.0, 2.0, 3.0])
    T = offset_pose(T0, 1.5, 10.0)
    x_axis = T0[:3, 0]
    assert np.allclose(T[:3, 3], T0[:3, 3] + 1.5 * x_axis)
    assert math.degrees(yaw_of(T)) == pytest.approx(40.0)
    assert np.allclose(T[:3, 1], T0[:3, 1])  # vertical axis unchanged
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))


def test_select_anchors_grid_and_names():
    T = straight(11, 1.0)
    frames = list(range(100, 111))
    a = select_anchors(T, frames, spacing=5.0, max_yaw_deg=30, lateral=(-1.5, 0, 1.5), yaw=(-10, 0, 10))
    assert len(a) == 3 * 9
    assert a[0].name == "f000100_l-1.5_y-10"
    assert {x.name for x in a if x.source_frame == 105} >= {"f000105_l+0_y+0", "f000105_l+1.5_y+10"}
    assert len({x.name for x in a}) == len(a)
    for x in a:
        assert "/" not in x.name and ".." not in x.name
        src = T[frames.index(x.source_frame)]
        assert np.allclose(x.T_world_cam, offset_pose(src, x.lateral_m, x.yaw_deg))
    centre = [x for x in a if x.lateral_m == 0 and x.yaw_deg == 0]
    assert [x.source_frame for x in centre] == [100, 105, 110]


def test_names_are_deterministic_and_clean():
    assert anchor_name(12, 1.5, -10) == "f000012_l+1.5_y-10"
    assert anchor_name(12, -0.0, 0.0) == "f000012_l+0_y+0"
    assert anchor_name(3, 0.1 + 0.2, 2.5) == "f000003_l+0.3_y+2.5"


def test_bad_arguments_refused():
    T = straight(5)
    with pytest.raises(InputError, match="spacing"):
        select_keyframes(T, 0.0, 10)
    with pytest.raises(InputError, match="max-yaw"):
        select_keyframes(T, 1.0, 0)
    with pytest.raises(InputError, match="yaw"):
        select_anchors(T, list(range(5)), spacing=1, max_yaw_deg=10, yaw=(95,))
    with pytest.raises(InputError, match="collide"):
        select_anchors(T, [0, 0, 1, 2, 3], spacing=0.5, max_yaw_deg=10)
