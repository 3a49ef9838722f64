"""Deformable nodes and the graph's composition at time t."""
import numpy as np
import torch

from gsmap.geometry import make_T
from gsmap.scene.deformable import DeformableNode
from gsmap.scene.gaussians import GaussianSet
from gsmap.scene.graph import SceneGraph
from gsmap.scene.nodes import BackgroundNode
from gsmap.scene.rigid import RigidNode
from gsmap.scene.sky import SkyNode

K = np.array([[40.0, 0, 31.5], [0, 40.0, 15.5], [0, 0, 1]])


def _gs(xyz, rgb=0.5, s=0.3):
    xyz = np.asarray(xyz, float)
    return GaussianSet.from_points(xyz, np.full((len(xyz), 3), rgb), scales=np.full(len(xyz), s), init_opacity=0.9)


def _ped(name="deformable_pedestrian_3"):
    T = np.stack([make_T(np.eye(3), [0, 0, 6 + 0.1 * f]) for f in range(4)])
    xyz = np.random.default_rng(0).uniform(-0.3, 0.3, (50, 3))
    return DeformableNode(name, _gs(xyz, s=0.05), np.arange(4), T, np.ones(4, bool), (0.8, 0.8, 1.8), 3, "Pedestrian")


def test_deformation_starts_at_identity_and_learns():
    node = _ped()
    w = node.world(1.0)
    np.testing.assert_allclose(w.means.detach().numpy(), node.gaussians.means.detach().numpy() + [0, 0, 6.1], atol=1e-5)
    w.means.sum().backward()
    assert node.mlp[-1].weight.grad.abs().sum() > 0          # the MLP gets gradients through F(G, e_h, t)
    assert node.embedding.grad is not None


def test_out_of_box_regulariser():
    node = _ped()
    assert float(node.regularisation(1.0)) == 0.0
    with torch.no_grad():
        node.mlp[-1].bias[:3] = torch.tensor([0.0, 0.0, 20.0])   # push every Gaussian far out of the box
    assert float(node.regularisation(1.0)) > 0.1


def test_deformable_store_round_trip():
    node = _ped()
    with torch.no_grad():
        for p in node.mlp.parameters():
            p.add_(0.05 * torch.randn_like(p))
    meta, tens = node.to_store()
    back = DeformableNode.from_store(node.name, meta, tens)
    for t in (0.0, 1.5, 3.0):
        torch.testing.assert_close(back.world(t).means, node.world(t).means)


def test_graph_composes_sky_and_static():
    bg = BackgroundNode(_gs([[0, 0, 8.0]], rgb=0.9, s=1.5), 20)
    car = RigidNode("rigid_car_1", _gs([[0, 0, 0.0]], rgb=0.1, s=0.4), np.array([0, 1]),
                    np.stack([make_T(np.eye(3), [1.0, 0, 5]), make_T(np.eye(3), [1.0, 0, 5])]), np.ones(2, bool),
                    (2, 1, 1), 1, "Car")
    sky = SkyNode.uniform(4, (0.0, 0.0, 1.0))
    g = SceneGraph(bg, [car], sky)
    with torch.no_grad():
        full = g.render(np.eye(4), K, 64, 32, t=0.0)
        stat = g.render(np.eye(4), K, 64, 32, t=0.0, static=True)
    # Eq. 4: C = C_G + (1 - O_G) C_sky
    torch.testing.assert_close(full.rgb, full.rgb_gaussians + (1 - full.alpha)[..., None] * torch.tensor([0, 0, 1.0]))
    assert len(full.slices) == 2 and len(stat.slices) == 1
    u = int(round(K[0, 0] * 1.0 / 5 + K[0, 2]))
    assert full.depth[15, u] < stat.depth[15, u]           # the car is in front of the background
    corner = stat.rgb[0, 0]
    torch.testing.assert_close(corner, torch.tensor([0, 0, 1.0]), atol=1e-3, rtol=0)  # empty corner shows the sky
