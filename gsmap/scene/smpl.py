"""SMPL nodes (Eq. 2): Gaussians bound to a body template, posed by linear
blend skinning and placed in world by T_h(t).

The body model is a user-supplied `.npz` in SMPL layout: v_template [V,3],
shapedirs [V,3,B], posedirs [V,3,(J-1)*9], J_regressor [J,V], weights [V,J],
kintree_table [2,J] (row 0: parent of each joint, root's parent any negative
or 2^32-1), faces [T,3]. Per-instance body parameters are a `.npz` with
frame_indices [F], betas [B], body_pose [F,J,3] (axis-angle per joint, joint 0
the global orientation) and optionally T_world_body [F,4,4] (else the box pose
with SMPL's y-up turned to the box's z-up).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from gsmap.errors import InputError
from gsmap.scene.gaussians import GaussianSet
from gsmap.scene.nodes import WorldGaussians
from gsmap.scene.rigid import RigidNode
from gsmap.scene.rotations import axis_angle_to_rotmat, quat_multiply, quat_to_rotmat

BODY_KEYS = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "faces")
# SMPL bodies are y-up, facing +z; boxes are z-up, facing +x.
T_BOX_BODY = np.array([[0, 0, 1, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)


@dataclass
class BodyModel:
    v_template: torch.Tensor   # [V,3]
    shapedirs: torch.Tensor    # [V,3,B]
    posedirs: torch.Tensor     # [V,3,P]
    J_regressor: torch.Tensor  # [J,V]
    weights: torch.Tensor      # [V,J]
    parents: np.ndarray        # [J] int, -1 for the root
    faces: np.ndarray          # [T,3]

    @property
    def num_joints(self) -> int:
        return int(self.J_regressor.shape[0])


def load_body_model(path: str | Path) -> BodyModel:
    """Read and check an SMPL-format `.npz` (no pickle: allow_pickle=False)."""
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read body model ({e})", path, "expected an SMPL-format .npz") from None
    missing = [k for k in BODY_KEYS if k not in z.files]
    if missing:
        raise InputError(f"body model lacks {', '.join(missing)}", path)
    v = np.asarray(z["v_template"], np.float64)
    V = v.shape[0]
    J = np.asarray(z["J_regressor"]).shape[0]
    kt = np.asarray(z["kintree_table"]).astype(np.int64)
    parents = kt[0].copy()
    parents[(parents < 0) | (parents >= J)] = -1
    checks = [
        (v.ndim == 2 and v.shape[1] == 3, "v_template must be [V,3]"),
        (z["shapedirs"].shape[:2] == (V, 3), "shapedirs must be [V,3,B]"),
        (z["posedirs"].shape[:2] == (V, 3) and z["posedirs"].shape[2] == (J - 1) * 9, "posedirs must be [V,3,(J-1)*9]"),
        (z["J_regressor"].shape == (J, V), "J_regressor must be [J,V]"),
        (z["weights"].shape == (V, J), "weights must be [V,J]"),
        (kt.shape == (2, J), "kintree_table must be [2,J]"),
        (parents[0] == -1 and np.all(parents[1:] < np.arange(1, J)), "joints must be ordered parents-first, joint 0 the root"),
    ]
    for ok, msg in checks:
        if not ok:
            raise InputError(msg, path)
    f = lambda k: torch.as_tensor(np.asarray(z[k], np.float64), dtype=torch.float32)  # noqa: E731
    return BodyModel(f("v_template"), f("shapedirs"), f("posedirs"), f("J_regressor"), f("weights"),
                     parents, np.asarray(z["faces"], np.int64))


def joint_transforms(body: BodyModel, betas: torch.Tensor, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """betas [B], pose [J,3] axis-angle -> (A [J,4,4] rest-relative joint
    transforms, v_posed [V,3] (shape + pose correctives, unskinned), R [J,3,3])."""
    B = body.shapedirs.shape[2]
    b = torch.zeros(B) if betas is None else betas[:B].float()
    v_shaped = body.v_template + torch.einsum("vcb,b->vc", body.shapedirs, b)
    Jr = body.J_regressor @ v_shaped                                   # [J,3]
    R = axis_angle_to_rotmat(pose.float())                              # [J,3,3]
    eye = torch.eye(3)
    pose_feat = (R[1:] - eye).reshape(-1)
    v_posed = v_shaped + torch.einsum("vcp,p->vc", body.posedirs, pose_feat)
    G: list[torch.Tensor] = []
    for j in range(body.num_joints):
        p = int(body.parents[j])
        local = torch.cat([torch.cat([R[j], (Jr[j] - (Jr[p] if p >= 0 else 0)).reshape(3, 1)], 1),
                           torch.tensor([[0.0, 0, 0, 1]])], 0)
        G.append(local if p < 0 else G[p] @ local)
    Gs = torch.stack(G)                                                  # [J,4,4]
    # Remove the rest-pose joint location so A maps rest-space points to posed points.
    corr = (Gs[:, :3, :3] @ Jr[:, :, None])[..., 0]
    A = Gs.clone()
    A[:, :3, 3] = Gs[:, :3, 3] - corr
    return A, v_posed, R


def lbs(body: BodyModel, betas: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """Posed vertices [V,3] by linear blend skinning (SMPL's Eq.)."""
    A, v_posed, _ = joint_transforms(body, betas, pose)
    T = torch.einsum("vj,jab->vab", body.weights, A)
    return (T[:, :3, :3] @ v_posed[:, :, None])[..., 0] + T[:, :3, 3]


def _rotmat_to_quat_t(R: torch.Tensor) -> torch.Tensor:
    from gsmap.geometry import rotmat_to_quat

    return torch.as_tensor(rotmat_to_quat(R.detach().double().numpy()), dtype=torch.float32)


def sample_body_points(body: BodyModel, betas: np.ndarray | None, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points on the rest-shape surface [n,3] and their skin weights [n,J]
    (barycentric blend of the face's vertex weights)."""
    rng = np.random.default_rng(seed)
    B = body.shapedirs.shape[2]
    b = torch.zeros(B) if betas is None else torch.as_tensor(betas[:B], dtype=torch.float32)
    v = (body.v_template + torch.einsum("vcb,b->vc", body.shapedirs, b)).numpy()
    F = body.faces
    tri = v[F]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    fid = rng.choice(len(F), size=n, p=area / area.sum()) if area.sum() > 0 else rng.integers(0, len(F), n)
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], 1)
    pts = (tri[fid] * bary[:, :, None]).sum(1)
    w = body.weights.numpy()[F[fid]]
    skin = (w * bary[:, :, None]).sum(1)
    return pts, skin / skin.sum(1, keepdims=True)


class SMPLNode(RigidNode):
    """A pedestrian with a skinned body; T_world_obj here is T_world_body (per frame)."""

    kind = "smpl"

    def __init__(self, name: str, gaussians: GaussianSet, frame_indices: np.ndarray, T_world_body: np.ndarray,
                 visible: np.ndarray, size, instance_id: int, label: str, *, joints_rest: np.ndarray,
                 parents: np.ndarray, skin_weights: np.ndarray, body_pose: np.ndarray):
        super().__init__(name, gaussians, frame_indices, T_world_body, visible, size, instance_id, label)
        order = np.argsort(frame_indices)
        self.joints_rest = torch.as_tensor(joints_rest, dtype=torch.float32)     # [J,3]
        self.parents = np.asarray(parents, dtype=np.int64)
        self.skin_weights = torch.as_tensor(skin_weights, dtype=torch.float32)    # [N,J]
        self.body_pose = torch.as_tensor(np.asarray(body_pose)[order], dtype=torch.float32).clone().requires_grad_(True)

    def extra_params(self) -> dict[str, torch.Tensor]:
        d = super().extra_params()
        d["body_pose"] = self.body_pose
        return d

    def _pose_at(self, t: float) -> torch.Tensor:
        i0, i1, a = self._bracket(t)
        return (1 - a) * self.body_pose[i0] + a * self.body_pose[i1]

    def _joint_A(self, pose: torch.Tensor) -> torch.Tensor:
        R = axis_angle_to_rotmat(pose)
        Jr = self.joints_rest
        G: list[torch.Tensor] = []
        for j in range(len(self.parents)):
            p = int(self.parents[j])
            local = torch.cat([torch.cat([R[j], (Jr[j] - (Jr[p] if p >= 0 else 0)).reshape(3, 1)], 1),
                               torch.tensor([[0.0, 0, 0, 1]])], 0)
            G.append(local if p < 0 else G[p] @ local)
        Gs = torch.stack(G)
        A = Gs.clone()
        A[:, :3, 3] = Gs[:, :3, 3] - (Gs[:, :3, :3] @ Jr[:, :, None])[..., 0]
        return A

    def local_gaussians(self, t: float) -> WorldGaussians:
        p = self.gaussians.params
        A = self._joint_A(self._pose_at(t))
        T = torch.einsum("nj,jab->nab", self.skin_weights, A)
        means = (T[:, :3, :3] @ p["means"][:, :, None])[..., 0] + T[:, :3, 3]
        # Rotation of each Gaussian: blend of joint quaternions (rotations of A are orthonormal).
        qj = _quat_from_R_t(A[:, :3, :3])
        sign = torch.where((qj @ qj[0]) < 0, -1.0, 1.0)[:, None]
        qg = self.skin_weights @ (qj * sign)
        quats = quat_multiply(qg, p["quats"])
        return WorldGaussians(means, quats, p["log_scales"], p["opacity_logits"], self.gaussians.sh)

    def to_store(self) -> tuple[dict, dict[str, torch.Tensor]]:
        meta, tens = super().to_store()
        tens["joints_rest"] = self.joints_rest.clone()
        tens["parents"] = torch.as_tensor(self.parents)
        tens["skin_weights"] = self.skin_weights.clone()
        tens["body_pose"] = self.body_pose.detach().clone()
        return meta, tens

    @classmethod
    def from_store(cls, name: str, meta: dict, tensors: dict[str, torch.Tensor]) -> "SMPLNode":
        return cls(name, GaussianSet.from_tensors(tensors), tensors["frame_indices"].numpy(),
                   tensors["T_world_obj"].double().numpy(), tensors["visible"].numpy().astype(bool),
                   tuple(meta["size"]), int(meta.get("instance_id", -1)), meta.get("label", "Pedestrian"),
                   joints_rest=tensors["joints_rest"].numpy(), parents=tensors["parents"].numpy(),
                   skin_weights=tensors["skin_weights"].numpy(), body_pose=tensors["body_pose"].numpy())


def _quat_from_R_t(R: torch.Tensor) -> torch.Tensor:
    """Differentiable R [J,3,3] -> q [J,4] (trace branch, safe for the moderate
    joint rotations of a body; falls back to numpy for near-180° rotations)."""
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    w = torch.sqrt(torch.clamp(1 + tr, min=1e-8)) / 2
    q = torch.stack([w, (R[:, 2, 1] - R[:, 1, 2]) / (4 * w), (R[:, 0, 2] - R[:, 2, 0]) / (4 * w),
                     (R[:, 1, 0] - R[:, 0, 1]) / (4 * w)], -1)
    bad = (1 + tr) < 1e-2
    if bool(bad.any()):
        q = torch.where(bad[:, None], _rotmat_to_quat_t(R), q)
    return q


def make_smpl_node(name: str, body: BodyModel, params_path: str | Path, instance,
                   n_gaussians: int = 3000, sh_degree: int = 3, seed: int = 0) -> SMPLNode:
    """An SMPL node from a body model and one instance's body-parameter `.npz`."""
    params_path = Path(params_path)
    try:
        z = np.load(params_path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read body parameters ({e})", params_path) from None
    for k in ("frame_indices", "betas", "body_pose"):
        if k not in z.files:
            raise InputError(f"body parameters lack '{k}'", params_path)
    fi = np.asarray(z["frame_indices"], np.int64)
    pose = np.asarray(z["body_pose"], np.float64)
    if pose.shape != (len(fi), body.num_joints, 3):
        raise InputError(f"body_pose must be [F={len(fi)},J={body.num_joints},3], got {list(pose.shape)}", params_path)
    if "T_world_body" in z.files:
        T = np.asarray(z["T_world_body"], np.float64)
    else:
        missing = [int(f) for f in fi if int(f) not in instance.T_world_obj]
        if missing:
            raise InputError(f"no box pose for frames {missing[:5]} and no T_world_body", params_path)
        T = np.array([instance.T_world_obj[int(f)] @ T_BOX_BODY for f in fi])
    betas = np.asarray(z["betas"], np.float64)
    pts, skin = sample_body_points(body, betas, n_gaussians, seed)
    A, _, _ = joint_transforms(body, torch.as_tensor(betas, dtype=torch.float32), torch.zeros(body.num_joints, 3))
    B = body.shapedirs.shape[2]
    v_shaped = body.v_template + torch.einsum("vcb,b->vc", body.shapedirs, torch.as_tensor(betas[:B], dtype=torch.float32))
    joints = (body.J_regressor @ v_shaped).numpy()
    rgb = np.full((len(pts), 3), 0.5)
    gs = GaussianSet.from_points(pts, rgb, sh_degree=sh_degree, init_opacity=0.5)
    vis = np.ones(len(fi), dtype=bool)
    return SMPLNode(name, gs, fi, T, vis, instance.size, instance.id, instance.label,
                    joints_rest=joints, parents=body.parents, skin_weights=skin, body_pose=pose)
