"""Rigid nodes (Eq. 1): Gaussians in an object's box frame moved to world by
the per-frame box pose T_v(t), refined in training by small SE(3) deltas;
poses between frames by slerp (rotation) and lerp (translation)."""
from __future__ import annotations

import numpy as np
import torch

from gsmap.geometry import rotmat_to_quat
from gsmap.scene.gaussians import GaussianSet
from gsmap.scene.nodes import Node, WorldGaussians
from gsmap.scene.rotations import axis_angle_to_quat, quat_multiply, quat_slerp, quat_to_rotmat


class RigidNode(Node):
    """An object moving rigidly.

    Args:
        frame_indices: [F] drive frame indices with a box pose, ascending.
        T_world_obj: [F,4,4] box-centre poses (x forward, y left, z up).
        visible: [F] bool, whether the object is in view at that frame.
        size: (l, w, h) of the box in metres.
    """

    kind = "rigid"

    def __init__(self, name: str, gaussians: GaussianSet, frame_indices: np.ndarray, T_world_obj: np.ndarray,
                 visible: np.ndarray, size: tuple[float, float, float], instance_id: int, label: str):
        super().__init__(name, gaussians)
        order = np.argsort(frame_indices)
        self.frame_indices = np.asarray(frame_indices, dtype=np.int64)[order]
        T = np.asarray(T_world_obj, dtype=np.float64)[order]
        self.visible = np.asarray(visible, dtype=bool)[order]
        self.size = tuple(float(s) for s in size)
        self.instance_id = int(instance_id)
        self.label = label
        # Base poses as quaternion + translation (float32 is ~1e-5 m at 100 m).
        self._q = torch.as_tensor(rotmat_to_quat(T[:, :3, :3]), dtype=torch.float32)
        self._t = torch.as_tensor(T[:, :3, 3], dtype=torch.float32)
        self.pose_delta = torch.zeros(len(self.frame_indices), 6, requires_grad=True)  # (axis-angle, t) in box frame

    @property
    def extent(self) -> float:
        return float(np.linalg.norm(self.size))

    def extra_params(self) -> dict[str, torch.Tensor]:
        return {"pose_delta": self.pose_delta}

    def _bracket(self, t: float) -> tuple[int, int, float] | None:
        fi = self.frame_indices
        if len(fi) == 0 or t < fi[0] - 0.5 or t > fi[-1] + 0.5:
            return None
        t = float(np.clip(t, fi[0], fi[-1]))
        j = int(np.searchsorted(fi, t, side="right"))
        i0 = max(j - 1, 0)
        i1 = min(j, len(fi) - 1)
        if i1 == i0 or fi[i1] == fi[i0]:
            return i0, i0, 0.0
        return i0, i1, (t - fi[i0]) / (fi[i1] - fi[i0])

    def active(self, t: float | None) -> bool:
        if t is None or len(self.gaussians) == 0:
            return False
        b = self._bracket(t)
        if b is None:
            return False
        i0, i1, a = b
        return bool(self.visible[i0] if a < 0.5 else self.visible[i1])

    def refined_pose(self, i: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(q [F,4], t [F,3]) of T_base ∘ Δ for all frames (or frame slot i)."""
        d = self.pose_delta if i is None else self.pose_delta[i:i + 1]
        qb = self._q if i is None else self._q[i:i + 1]
        tb = self._t if i is None else self._t[i:i + 1]
        q = quat_multiply(qb, axis_angle_to_quat(d[:, :3]))
        t = tb + (quat_to_rotmat(qb) @ d[:, 3:, None])[..., 0]
        return q, t

    def pose_at(self, t: float) -> tuple[torch.Tensor, torch.Tensor]:
        """T_world_obj(t) as (q [4], trans [3]); slerp between neighbouring frames."""
        b = self._bracket(t)
        if b is None:
            raise ValueError(f"{self.name} has no pose at t={t}")
        i0, i1, a = b
        q0, t0 = self.refined_pose(i0)
        if i1 == i0:
            return q0[0], t0[0]
        q1, t1 = self.refined_pose(i1)
        return quat_slerp(q0[0], q1[0], a), (1 - a) * t0[0] + a * t1[0]

    def T_world_obj_at(self, t: float) -> np.ndarray:
        q, tr = self.pose_at(t)
        T = np.eye(4)
        T[:3, :3] = quat_to_rotmat(q.detach()).double().numpy()
        T[:3, 3] = tr.detach().double().numpy()
        return T

    def local_gaussians(self, t: float) -> WorldGaussians:
        p = self.gaussians.params
        return WorldGaussians(p["means"], p["quats"], p["log_scales"], p["opacity_logits"], self.gaussians.sh)

    def world(self, t: float | None) -> WorldGaussians:
        loc = self.local_gaussians(t)
        q, tr = self.pose_at(t)
        R = quat_to_rotmat(q)
        return WorldGaussians(loc.means @ R.T + tr, quat_multiply(q.expand_as(loc.quats), loc.quats),
                              loc.log_scales, loc.opacity_logits, loc.sh, R)

    def regularisation(self, t: float | None) -> torch.Tensor:
        """Temporal smoothness of the pose refinements (consecutive frames)."""
        d = self.pose_delta
        if len(d) < 2:
            return torch.zeros(())
        return ((d[1:] - d[:-1]) ** 2).sum(-1).mean()

    def refined_T_world_obj(self) -> np.ndarray:
        q, t = self.refined_pose()
        T = np.tile(np.eye(4), (len(q), 1, 1))
        T[:, :3, :3] = quat_to_rotmat(q.detach()).double().numpy()
        T[:, :3, 3] = t.detach().double().numpy()
        return T

    def store_meta(self) -> dict:
        return {"instance_id": self.instance_id, "label": self.label, "size": list(self.size)}

    def to_store(self) -> tuple[dict, dict[str, torch.Tensor]]:
        tens = self.gaussians.to_tensors()
        tens["frame_indices"] = torch.as_tensor(self.frame_indices, dtype=torch.int64)
        tens["T_world_obj"] = torch.as_tensor(self.refined_T_world_obj(), dtype=torch.float64)
        tens["visible"] = torch.as_tensor(self.visible.astype(np.uint8))
        return self.store_meta(), tens

    @classmethod
    def from_store(cls, name: str, meta: dict, tensors: dict[str, torch.Tensor]) -> "RigidNode":
        return cls(name, GaussianSet.from_tensors(tensors), tensors["frame_indices"].numpy(),
                   tensors["T_world_obj"].double().numpy(), tensors["visible"].numpy().astype(bool),
                   tuple(meta["size"]), int(meta.get("instance_id", -1)), meta.get("label", "Car"))
