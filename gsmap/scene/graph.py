"""The scene graph: all nodes composed at time t and rendered in ONE
rasterizer call, then composited with the sky, C = C_G + (1 - O_G) C_sky.

Time t is a (fractional) frame index of the source drive. `static=True`
renders the background and the sky only (what anchors use).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from gsmap.scene.deformable import DeformableNode
from gsmap.scene.nodes import BackgroundNode, Node, WorldGaussians
from gsmap.scene.rigid import RigidNode
from gsmap.scene.sh import eval_sh
from gsmap.scene.sky import SkyNode
from gsmap.scene.smpl import SMPLNode

NODE_CLASSES = {"background": BackgroundNode, "rigid": RigidNode, "deformable": DeformableNode, "smpl": SMPLNode}


@dataclass
class GraphRender:
    rgb: torch.Tensor                  # [H,W,3] composite with the sky
    depth: torch.Tensor                # [H,W] expected z-depth of the Gaussians (0 where alpha == 0)
    alpha: torch.Tensor                # [H,W] O_G
    rgb_gaussians: torch.Tensor        # [H,W,3] C_G
    means2d: torch.Tensor | None       # [N,2] of the concatenated Gaussians (retain_grad for densification)
    radii: torch.Tensor | None         # [N]
    slices: list = field(default_factory=list)   # (node, start, count, indices into the node or None=all)
    log_scales: torch.Tensor | None = None  # [N,3] of the rendered Gaussians (regularisers)
    info: dict = field(default_factory=dict)


def camera_tensors(T_world_cam: np.ndarray | torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(T_cam_world [4,4] f32, camera centre [3])."""
    T = torch.as_tensor(np.asarray(T_world_cam, dtype=np.float64) if not torch.is_tensor(T_world_cam) else T_world_cam)
    T = T.double()
    R, t = T[:3, :3], T[:3, 3]
    Tcw = torch.eye(4, dtype=torch.float64)
    Tcw[:3, :3] = R.T
    Tcw[:3, 3] = -R.T @ t
    return Tcw.float(), t.float()


class SceneGraph:
    def __init__(self, background: BackgroundNode | None, dynamic: list[Node] | None = None, sky: SkyNode | None = None):
        self.background = background
        self.dynamic = list(dynamic or [])
        self.sky = sky

    def gaussian_nodes(self) -> list[Node]:
        return ([self.background] if self.background is not None else []) + self.dynamic

    def num_gaussians(self) -> int:
        return sum(len(n.gaussians) for n in self.gaussian_nodes())

    @staticmethod
    def _visible(means: torch.Tensor, log_scales: torch.Tensor, Tcw: torch.Tensor, K: torch.Tensor,
                 width: int, height: int) -> torch.Tensor:
        """Indices of Gaussians that can touch the image: centre in front of the
        camera and within the image grown by the Gaussian's 3-sigma footprint."""
        m = means.detach()
        pc = m @ Tcw[:3, :3].T + Tcw[:3, 3]
        z = pc[:, 2]
        zc = z.clamp_min(1e-3)
        r = 3 * log_scales.detach().max(-1).values.exp() * K[0, 0] / zc
        u = K[0, 0] * pc[:, 0] / zc + K[0, 2]
        v = K[1, 1] * pc[:, 1] / zc + K[1, 2]
        ok = (z > 0.05) & (u > -r - 2) & (u < width + r + 1) & (v > -r - 2) & (v < height + r + 1)
        return torch.nonzero(ok)[:, 0]

    def gather(self, t: float | None, static: bool, cam_centre: torch.Tensor, sh_degree: int | None,
               Tcw: torch.Tensor | None = None, K: torch.Tensor | None = None, width: int = 0, height: int = 0):
        """World-space means, quats, scales, opacities, colours [N,3] of the
        nodes present at t (frustum-culled if the camera is given), and their
        slices (node, start, count, indices into the node's Gaussians)."""
        parts, slices, start = [], [], 0
        for node in self.gaussian_nodes():
            if node.kind != "background" and (static or t is None or not node.active(t)):
                continue
            if len(node.gaussians) == 0:
                continue
            w = node.world(t)
            idx = None
            if Tcw is not None:
                idx = self._visible(w.means, w.log_scales, Tcw, K, width, height)
                if len(idx) == 0:
                    continue
                if len(idx) < len(node.gaussians):
                    w = WorldGaussians(w.means[idx], w.quats[idx], w.log_scales[idx], w.opacity_logits[idx],
                                       w.sh[idx], w.R_world_local)
                else:
                    idx = None
            dirs = w.means.detach() - cam_centre
            if w.R_world_local is not None:
                dirs = dirs @ w.R_world_local.detach()    # into the node frame: SH live there
            dirs = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-9)
            deg = node.gaussians.sh_degree if sh_degree is None else min(sh_degree, node.gaussians.sh_degree)
            n = w.means.shape[0]
            parts.append((w.means, w.quats, w.log_scales, w.opacity_logits, w.sh, dirs, deg))
            slices.append((node, start, n, idx))
            start += n
        if not parts:
            return None, slices
        means, quats, log_scales, logits = (torch.cat([p[i] for p in parts]) for i in range(4))
        if len({(p[4].shape[1:], p[6]) for p in parts}) == 1:
            # One SH evaluation for all nodes (a graph has ~15 of them; per-node calls
            # cost more in op dispatch than in arithmetic).
            rgb = eval_sh(torch.cat([p[4] for p in parts]), torch.cat([p[5] for p in parts]), parts[0][6])
        else:
            rgb = torch.cat([eval_sh(p[4], p[5], p[6]) for p in parts])
        return [means, quats, torch.exp(log_scales), torch.sigmoid(logits), rgb, log_scales], slices

    def render(self, T_world_cam, K, width: int, height: int, *, t: float | None = None, static: bool = False,
               sh_degree: int | None = None, backend: str = "cpu", near: float = 0.1, far: float = 2000.0,
               with_sky: bool = True) -> GraphRender:
        from gsmap.render import Camera, Gaussians, rasterize

        Tcw, centre = camera_tensors(T_world_cam)
        Kt = torch.as_tensor(np.asarray(K), dtype=torch.float32) if not torch.is_tensor(K) else K.float()
        cat, slices = self.gather(t, static, centre, sh_degree, Tcw, Kt, int(width), int(height))
        if cat is None:
            rgb_g = torch.zeros(height, width, 3)
            depth = torch.zeros(height, width)
            alpha = torch.zeros(height, width)
            means2d = radii = None
            info: dict = {}
        else:
            g = Gaussians(means=cat[0], quats=cat[1], scales=cat[2], opacities=cat[3], colors=cat[4])
            cam = Camera(K=Kt, T_cam_world=Tcw, width=int(width), height=int(height), near=near, far=far)
            r = rasterize(g, cam, backend=backend)
            rgb_g, depth, alpha, means2d, radii, info = r.rgb, r.depth, r.alpha, r.means2d, r.radii, r.info
        rgb = rgb_g
        log_scales = cat[5] if cat is not None else None
        if with_sky and self.sky is not None:
            R_world_cam = torch.as_tensor(np.asarray(T_world_cam, dtype=np.float64)[:3, :3] if not torch.is_tensor(T_world_cam)
                                          else T_world_cam[:3, :3].double()).float()
            rgb = rgb_g + (1 - alpha)[..., None] * self.sky.render(Kt, R_world_cam, width, height)
        return GraphRender(rgb, depth, alpha, rgb_g, means2d, radii, slices=slices, info=info, log_scales=log_scales)

    # ------------------------------------------------------------------ map store
    def to_node_data(self) -> list:
        from gsmap.io.map_store import NodeData

        out = []
        for n in self.gaussian_nodes() + ([self.sky] if self.sky is not None else []):
            meta, tens = n.to_store()
            out.append(NodeData(n.name, n.kind, {k: v.detach().cpu().contiguous() for k, v in tens.items()}, meta))
        return out

    @classmethod
    def from_map(cls, map_data) -> "SceneGraph":
        """Rebuild the graph (incl. deformation MLPs and skinning) from a loaded map."""
        bg, dyn, sky = None, [], None
        for nd in map_data.nodes.values():
            if nd.type == "sky":
                sky = SkyNode.from_store(nd.name, nd.meta, nd.tensors)
            elif nd.type == "background":
                bg = BackgroundNode.from_store(nd.name, nd.meta, nd.tensors)
            else:
                dyn.append(node_from_store(nd))
        return cls(bg, dyn, sky)


def node_from_store(nd) -> Node:
    cls = NODE_CLASSES[nd.type]
    meta = dict(nd.meta)
    meta.setdefault("size", [1.0, 1.0, 1.0])
    return cls.from_store(nd.name, meta, nd.tensors)


def _evaluator(nd, frame: int):
    """map_store evaluator: world-space Gaussians of a deformable/smpl node at a frame."""
    node = getattr(nd, "_scene_node", None)
    if node is None:
        node = node_from_store(nd)
        nd._scene_node = node
    if not node.active(float(frame)):
        return None
    with torch.no_grad():
        w = node.world(float(frame))
    return {"means": w.means.detach(), "quats": w.quats.detach()}


def register_map_evaluators() -> None:
    """Let gsmap.io.map_store.load_gaussians deform deformable and SMPL nodes."""
    from gsmap.io.map_store import register_evaluator

    register_evaluator("deformable", _evaluator)
    register_evaluator("smpl", _evaluator)


register_map_evaluators()
