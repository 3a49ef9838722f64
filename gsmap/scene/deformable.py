"""Deformable nodes (Eq. 3): Gaussians in the box frame, deformed by a small
MLP F(G, e_h, t) -> (Δposition, Δrotation) shared by all such instances'
architecture but with per-instance weights and embedding e_h, then moved to
world by the box pose T_h(t) like a rigid node."""
from __future__ import annotations

import math

import numpy as np
import torch

from gsmap.scene.gaussians import GaussianSet
from gsmap.scene.nodes import WorldGaussians
from gsmap.scene.rigid import RigidNode

DEFAULT_MLP = {"embed_dim": 16, "hidden": [64, 64], "pos_freqs": 4, "time_freqs": 6, "out": 7}


def _fourier(x: torch.Tensor, n: int) -> torch.Tensor:
    """x [N,D] -> [N, D*(1+2n)] positional encoding."""
    out = [x]
    for k in range(n):
        f = (2.0 ** k) * math.pi
        out += [torch.sin(f * x), torch.cos(f * x)]
    return torch.cat(out, -1)


def build_mlp(arch: dict) -> torch.nn.Sequential:
    """The deformation MLP described by `arch` (stored in the map's meta["mlp"]);
    the last layer starts at zero so training starts from the undeformed shape."""
    d_in = 3 * (1 + 2 * arch["pos_freqs"]) + (1 + 2 * arch["time_freqs"]) + arch["embed_dim"]
    layers: list[torch.nn.Module] = []
    for h in arch["hidden"]:
        layers += [torch.nn.Linear(d_in, h), torch.nn.ReLU()]
        d_in = h
    last = torch.nn.Linear(d_in, arch["out"])
    torch.nn.init.zeros_(last.weight)
    torch.nn.init.zeros_(last.bias)
    layers.append(last)
    return torch.nn.Sequential(*layers)


class DeformableNode(RigidNode):
    kind = "deformable"

    def __init__(self, *args, mlp_arch: dict | None = None, seed: int = 0, **kw):
        super().__init__(*args, **kw)
        self.mlp_arch = dict(DEFAULT_MLP if mlp_arch is None else mlp_arch)
        g = torch.random.fork_rng()
        with g:
            torch.manual_seed(seed + self.instance_id * 7919)
            self.mlp = build_mlp(self.mlp_arch)
            self.embedding = (0.01 * torch.randn(self.mlp_arch["embed_dim"])).requires_grad_(True)
        for p in self.mlp.parameters():
            p.requires_grad_(True)
        fi = self.frame_indices
        self._t0, self._t1 = float(fi[0]), float(max(fi[-1], fi[0] + 1))

    def extra_params(self) -> dict[str, torch.Tensor]:
        d = super().extra_params()
        d["embedding"] = self.embedding
        for k, v in self.mlp.named_parameters():
            d[f"mlp.{k}"] = v
        return d

    def deformation(self, t: float) -> tuple[torch.Tensor, torch.Tensor]:
        """(Δmeans [N,3] in metres, Δquats [N,4]) at time t."""
        p = self.gaussians.params
        half = torch.tensor(self.size, dtype=torch.float32) / 2
        x = p["means"].detach() / half.clamp_min(0.1)          # box-normalised positions in ~[-1,1]
        tau = torch.full((x.shape[0], 1), (t - self._t0) / (self._t1 - self._t0), dtype=torch.float32)
        e = self.embedding.expand(x.shape[0], -1)
        out = self.mlp(torch.cat([_fourier(x, self.mlp_arch["pos_freqs"]), _fourier(tau, self.mlp_arch["time_freqs"]), e], -1))
        return out[:, :3] * half.clamp_min(0.1) * 0.5, out[:, 3:7]

    def local_gaussians(self, t: float) -> WorldGaussians:
        p = self.gaussians.params
        dx, dq = self.deformation(t)
        return WorldGaussians(p["means"] + dx, p["quats"] + dq, p["log_scales"], p["opacity_logits"], self.gaussians.sh)

    def regularisation(self, t: float | None) -> torch.Tensor:
        """Pose smoothness + deformed Gaussians pushed back inside the (10% enlarged) box."""
        reg = super().regularisation(t)
        if t is None or not self.active(t):
            return reg
        loc = self.local_gaussians(t)
        half = torch.tensor(self.size, dtype=torch.float32) / 2 * 1.1
        out = torch.relu(loc.means.abs() - half)
        return reg + (out ** 2).sum(-1).mean()

    def store_meta(self) -> dict:
        m = super().store_meta()
        m["mlp"] = self.mlp_arch
        return m

    def to_store(self) -> tuple[dict, dict[str, torch.Tensor]]:
        meta, tens = super().to_store()
        tens["embedding"] = self.embedding.detach().clone()
        for k, v in self.mlp.state_dict().items():
            tens[f"mlp.{k}"] = v.detach().clone()
        return meta, tens

    @classmethod
    def from_store(cls, name: str, meta: dict, tensors: dict[str, torch.Tensor]) -> "DeformableNode":
        node = cls(name, GaussianSet.from_tensors(tensors), tensors["frame_indices"].numpy(),
                   tensors["T_world_obj"].double().numpy(), tensors["visible"].numpy().astype(bool),
                   tuple(meta["size"]), int(meta.get("instance_id", -1)), meta.get("label", "Pedestrian"),
                   mlp_arch=meta["mlp"])
        node.mlp.load_state_dict({k[4:]: v.float() for k, v in tensors.items() if k.startswith("mlp.")})
        with torch.no_grad():
            node.embedding.copy_(tensors["embedding"].float())
        return node
