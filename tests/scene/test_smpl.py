"""SMPL nodes on a small synthetic skinned model in SMPL's .npz layout:
a three-joint 'arm' (a square tube along +y) with hard and blended weights."""
import numpy as np
import pytest
import torch

from gsmap.errors import InputError
from gsmap.geometry import make_T, so3_exp
from gsmap.kitti.drive import Instance
from gsmap.scene.smpl import lbs, load_body_model, make_smpl_node

HEIGHTS = np.arange(0.0, 3.01, 0.25)


def write_arm_model(path):
    ring = np.array([[0.1, 0, 0.1], [-0.1, 0, 0.1], [-0.1, 0, -0.1], [0.1, 0, -0.1]])
    v = np.concatenate([ring + [0, h, 0] for h in HEIGHTS])
    V, J = len(v), 3
    faces = []
    for i in range(len(HEIGHTS) - 1):
        for k in range(4):
            a, b = 4 * i + k, 4 * i + (k + 1) % 4
            faces += [[a, b, a + 4], [b, b + 4, a + 4]]
    w = np.zeros((V, J))
    for i, h in enumerate(HEIGHTS):
        j = min(int(np.floor(h)), 2)
        w[4 * i:4 * i + 4, j] = 1.0
    Jreg = np.zeros((J, V))
    for j in range(J):
        i = int(np.argmin(abs(HEIGHTS - j)))
        Jreg[j, 4 * i:4 * i + 4] = 0.25
    shapedirs = np.zeros((V, 3, 2))
    shapedirs[:, 0, 0] = v[:, 0]          # beta0: thicker
    shapedirs[:, 2, 0] = v[:, 2]
    shapedirs[:, 1, 1] = 0.1 * v[:, 1]    # beta1: longer
    posedirs = np.zeros((V, 3, (J - 1) * 9))
    kintree = np.array([[4294967295, 0, 1], [0, 1, 2]], dtype=np.int64)
    np.savez(path, v_template=v, shapedirs=shapedirs, posedirs=posedirs, J_regressor=Jreg, weights=w,
             kintree_table=kintree, faces=np.array(faces))
    return path


@pytest.fixture()
def body(tmp_path):
    return load_body_model(write_arm_model(tmp_path / "arm.npz"))


def Rz(a):
    return so3_exp([0, 0, a])


def test_rest_pose_is_the_shaped_template(body):
    v = lbs(body, torch.zeros(2), torch.zeros(3, 3))
    torch.testing.assert_close(v, body.v_template)
    betas = torch.tensor([1.0, 0.0])
    v2 = lbs(body, betas, torch.zeros(3, 3))
    torch.testing.assert_close(v2[:, 0], body.v_template[:, 0] * 2)   # beta0 doubles the thickness


def test_bending_the_middle_joint(body):
    pose = torch.zeros(3, 3)
    pose[1, 2] = np.pi / 2                     # joint 1 (at y=1) about z
    v = lbs(body, torch.zeros(2), pose).numpy()
    v0 = body.v_template.numpy()
    J1 = np.array([0.0, 1.0, 0.0])
    w = body.weights.numpy()
    moved = v0 @ Rz(np.pi / 2).T + (J1 - Rz(np.pi / 2) @ J1)
    below = w[:, 0] == 1
    np.testing.assert_allclose(v[below], v0[below], atol=1e-5)
    child = (w[:, 1] == 1) | (w[:, 2] == 1)    # joint 2 inherits joint 1's rotation
    np.testing.assert_allclose(v[child], moved[child], atol=1e-5)
    tip = v[np.argmax(v0[:, 1])]
    assert tip[0] < -1.9 and abs(tip[1] - 1.0) < 0.2   # the arm now points along -x


def test_root_rotation_turns_everything(body):
    pose = torch.zeros(3, 3)
    pose[0] = torch.tensor([0.3, 0.0, 0.0])
    v = lbs(body, torch.zeros(2), pose).numpy()
    np.testing.assert_allclose(v, body.v_template.numpy() @ so3_exp([0.3, 0, 0]).T, atol=1e-5)


def test_missing_key_is_refused(tmp_path):
    p = write_arm_model(tmp_path / "arm.npz")
    z = dict(np.load(p))
    del z["J_regressor"]
    np.savez(tmp_path / "bad.npz", **z)
    with pytest.raises(InputError, match="J_regressor"):
        load_body_model(tmp_path / "bad.npz")


def test_smpl_node_gaussians_follow_the_skeleton(body, tmp_path):
    fi = np.array([0, 1, 2])
    pose = np.zeros((3, 3, 3))
    pose[2, 1, 2] = np.pi / 2
    T = np.stack([make_T(np.eye(3), [5, 0, float(f)]) for f in fi])
    np.savez(tmp_path / "7.npz", frame_indices=fi, betas=np.zeros(2), body_pose=pose, T_world_body=T)
    inst = Instance(7, "Pedestrian", (0.5, 0.5, 1.8), {int(f): T[i] for i, f in enumerate(fi)})
    node = make_smpl_node("smpl_pedestrian_7", body, tmp_path / "7.npz", inst, n_gaussians=200, seed=0)
    assert len(node.gaussians) == 200 and node.active(1.0)
    rest = node.gaussians.means.detach().numpy()
    w0 = node.world(0.0).means.detach().numpy()
    np.testing.assert_allclose(w0, rest + [5, 0, 0], atol=1e-5)
    w2 = node.world(2.0).means.detach().numpy()
    upper = node.skin_weights.numpy()[:, 1:].sum(1) > 0.999
    J1 = np.array([0.0, 1.0, 0.0])
    expect = rest[upper] @ Rz(np.pi / 2).T + (J1 - Rz(np.pi / 2) @ J1) + [5, 0, 2]
    np.testing.assert_allclose(w2[upper], expect, atol=1e-4)
    # Interpolated body pose at t=1.5: halfway bend.
    w15 = node.world(1.5)
    w15.means.sum().backward()
    assert node.body_pose.grad is not None and node.body_pose.grad[1:].abs().sum() > 0
    meta, tens = node.to_store()
    from gsmap.scene.smpl import SMPLNode

    back = SMPLNode.from_store(node.name, meta, tens)
    np.testing.assert_allclose(back.world(2.0).means.detach().numpy(), w2, atol=1e-5)
