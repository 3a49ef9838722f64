"""Rigid nodes: poses from tracklets, slerp between frames, refinement deltas, store round trip."""
import numpy as np
import torch

from gsmap.geometry import interpolate_T, make_T, so3_exp
from gsmap.scene.gaussians import GaussianSet
from gsmap.scene.rigid import RigidNode


def _node():
    T0 = make_T(so3_exp([0, 0, 0.1]), [1, 2, 3])
    T1 = make_T(so3_exp([0, 0, 0.5]), [3, 2, 5])
    T2 = make_T(so3_exp([0, 0.2, 0.5]), [5, 2, 6])
    xyz = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1]])
    gs = GaussianSet.from_points(xyz, np.full((3, 3), 0.5), scales=np.full(3, 0.1))
    return RigidNode("rigid_car_1", gs, np.array([10, 12, 14]), np.stack([T0, T1, T2]), np.array([1, 1, 0], bool),
                     (4, 2, 1.5), 1, "Car"), (T0, T1, T2)


def test_pose_at_frames_and_between():
    node, (T0, T1, T2) = _node()
    np.testing.assert_allclose(node.T_world_obj_at(12), T1, atol=1e-5)
    np.testing.assert_allclose(node.T_world_obj_at(11), interpolate_T(T0, T1, 0.5), atol=1e-5)
    np.testing.assert_allclose(node.T_world_obj_at(13.5), interpolate_T(T1, T2, 0.75), atol=1e-5)


def test_active_only_on_track_and_visible():
    node, _ = _node()
    assert node.active(10) and node.active(11.2)
    assert not node.active(14)       # not visible there
    assert not node.active(3) and not node.active(20)
    assert not node.active(None)


def test_world_means_follow_the_box():
    node, (T0, _, _) = _node()
    w = node.world(10.0)
    expect = node.gaussians.means.detach().numpy() @ T0[:3, :3].T + T0[:3, 3]
    np.testing.assert_allclose(w.means.detach().numpy(), expect, atol=1e-5)


def test_pose_delta_refines_and_gets_gradients():
    node, (T0, _, _) = _node()
    w = node.world(10.0)
    w.means.sum().backward()
    assert node.pose_delta.grad[0].abs().sum() > 0
    assert node.pose_delta.grad[2].abs().sum() == 0
    with torch.no_grad():
        node.pose_delta[0, 3] = 0.5              # 0.5 m along the box's x axis
    np.testing.assert_allclose(node.T_world_obj_at(10)[:3, 3], T0[:3, 3] + 0.5 * T0[:3, 0], atol=1e-5)


def test_smoothness_regulariser():
    node, _ = _node()
    assert float(node.regularisation(10)) == 0.0
    with torch.no_grad():
        node.pose_delta[1, 3] = 0.1
    assert float(node.regularisation(10)) > 0


def test_store_round_trip_keeps_refined_poses():
    node, _ = _node()
    with torch.no_grad():
        node.pose_delta[1] = torch.tensor([0.0, 0, 0.05, 0.2, 0, 0])
    meta, tens = node.to_store()
    assert tens["T_world_obj"].dtype == torch.float64 and tens["visible"].dtype == torch.uint8
    back = RigidNode.from_store(node.name, meta, tens)
    for t in (10, 11.3, 12):
        np.testing.assert_allclose(back.T_world_obj_at(t), node.T_world_obj_at(t), atol=1e-5)
