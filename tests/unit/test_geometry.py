import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from gsmap import geometry as g


def random_T(rng):
    R = g.so3_exp(rng.normal(size=3))
    return g.make_T(R, rng.normal(size=3) * 10)


def test_invert_and_transform_points():
    rng = np.random.default_rng(0)
    T = random_T(rng)
    p = rng.normal(size=(20, 3))
    q = g.transform_points(T, p)
    np.testing.assert_allclose(g.transform_points(g.invert_T(T), q), p, atol=1e-12)
    np.testing.assert_allclose(g.invert_T(T) @ T, np.eye(4), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=3, max_size=3))
def test_quat_rotmat_round_trip(w):
    R = g.so3_exp(np.array(w))
    q = g.rotmat_to_quat(R)
    assert q[0] >= 0
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-12)
    np.testing.assert_allclose(g.quat_to_rotmat(q), R, atol=1e-9)


def test_quat_order_conversions():
    q = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(g.quat_wxyz_to_xyzw(q), [0.2, 0.3, 0.4, 0.1])
    np.testing.assert_array_equal(g.quat_xyzw_to_wxyz(g.quat_wxyz_to_xyzw(q)), q)


def test_so3_log_exp():
    w = np.array([0.3, -0.2, 1.1])
    np.testing.assert_allclose(g.so3_log(g.so3_exp(w)), w, atol=1e-10)


def test_pose_error_known_values():
    T0 = np.eye(4)
    T1 = g.make_T(g.so3_exp([0, np.radians(2.0), 0]), [0.03, 0.0, 0.04])
    dt, dr = g.pose_error(T1, T0)
    assert dt == pytest.approx(0.05)
    assert np.degrees(dr) == pytest.approx(2.0)


def test_rotation_angle_near_pi_is_accurate():
    R = g.so3_exp([np.pi - 1e-7, 0, 0])
    assert g.rotation_angle(R) == pytest.approx(np.pi - 1e-7, abs=1e-6)


def test_slerp_and_interpolate_midpoint():
    T0 = np.eye(4)
    T1 = g.make_T(g.so3_exp([0, 0, 1.0]), [2.0, 0, 0])
    Tm = g.interpolate_T(T0, T1, 0.5)
    assert g.rotation_angle(Tm[:3, :3]) == pytest.approx(0.5)
    np.testing.assert_allclose(Tm[:3, 3], [1.0, 0, 0])
    np.testing.assert_allclose(g.interpolate_T(T0, T1, 1.0), T1, atol=1e-12)


def test_is_rigid_and_yaw():
    assert g.is_rigid(np.eye(4))
    bad = np.eye(4)
    bad[0, 0] = np.nan
    assert not g.is_rigid(bad)
    assert not g.is_rigid(np.diag([1, 1, -1, 1.0]))
    # camera looking along +x in a -y-up world has yaw +90°
    T = g.make_T(g.so3_exp([0, np.pi / 2, 0]), [0, 0, 0])
    assert np.degrees(g.yaw_of(T)) == pytest.approx(90.0)
