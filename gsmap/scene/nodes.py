"""Scene-graph nodes: what every node shares, the background node, and the
world-space Gaussians a node hands to the renderer at time t."""
from __future__ import annotations

import abc
from dataclasses import dataclass

import torch

from gsmap.scene.gaussians import GaussianSet


@dataclass
class WorldGaussians:
    """One node's Gaussians in world space at time t."""

    means: torch.Tensor          # [N,3]
    quats: torch.Tensor          # [N,4] (w,x,y,z), not necessarily unit
    log_scales: torch.Tensor     # [N,3]
    opacity_logits: torch.Tensor # [N]
    sh: torch.Tensor             # [N,K,3]
    R_world_local: torch.Tensor | None = None  # [3,3]: rotates view directions into the node frame for SH


class Node(abc.ABC):
    """Base of all nodes. `gaussians` live in the node's local frame;
    `extra_params()` are the node's other trainable tensors (poses, MLP, ...)."""

    kind: str = "node"

    def __init__(self, name: str, gaussians: GaussianSet | None):
        self.name = name
        self.gaussians = gaussians

    def extra_params(self) -> dict[str, torch.Tensor]:
        return {}

    def active(self, t: float | None) -> bool:
        return self.gaussians is not None and len(self.gaussians) > 0

    @abc.abstractmethod
    def world(self, t: float | None) -> WorldGaussians:
        """The node's Gaussians in world coordinates at time t."""

    def regularisation(self, t: float | None) -> torch.Tensor:
        return torch.zeros(())

    @property
    @abc.abstractmethod
    def extent(self) -> float:
        """Size used to scale densification thresholds (metres)."""

    # Map store: meta (JSON-able) and tensors.
    @abc.abstractmethod
    def to_store(self) -> tuple[dict, dict[str, torch.Tensor]]:
        """(meta, tensors) for the map store."""


class BackgroundNode(Node):
    """Static Gaussians in world coordinates."""

    kind = "background"

    def __init__(self, gaussians: GaussianSet, extent: float, name: str = "background"):
        super().__init__(name, gaussians)
        self._extent = float(extent)

    @property
    def extent(self) -> float:
        return self._extent

    def world(self, t: float | None) -> WorldGaussians:
        p = self.gaussians.params
        return WorldGaussians(p["means"], p["quats"], p["log_scales"], p["opacity_logits"], self.gaussians.sh, None)

    def to_store(self) -> tuple[dict, dict[str, torch.Tensor]]:
        return {"extent": self._extent}, self.gaussians.to_tensors()

    @classmethod
    def from_store(cls, name: str, meta: dict, tensors: dict[str, torch.Tensor]) -> "BackgroundNode":
        return cls(GaussianSet.from_tensors(tensors), float(meta.get("extent", 50.0)), name=name)
