"""Training checkpoints in MAP/checkpoints/: tensors (nodes, optimizer moments,
densification stats) in safetensors, the rest (step, RNG states, node
structure, optimizer steps, history) in JSON. Both written atomically, the JSON
last and naming the tensor file's sha256, then `latest.json` pointing at it:
a crash at any moment leaves the previous checkpoint intact."""
from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np
import torch

from gsmap.errors import InputError
from gsmap.io.atomic import atomic_write_bytes, atomic_write_json, sha256_file

CKPT_DIR = "checkpoints"


def _node_tensors(graph) -> tuple[dict[str, torch.Tensor], list[dict]]:
    tens, nodes = {}, []
    for node in graph.gaussian_nodes() + ([graph.sky] if graph.sky is not None else []):
        meta, t = node.to_store()
        if hasattr(node, "pose_delta"):
            # Base (unrefined) poses and the deltas separately, so resuming continues exactly.
            t["base_q"] = node._q.detach().clone()
            t["base_t"] = node._t.detach().clone()
            t["pose_delta"] = node.pose_delta.detach().clone()
        for k, v in t.items():
            tens[f"node/{node.name}/{k}"] = v.detach().contiguous()
        nodes.append({"name": node.name, "kind": node.kind, "meta": meta})
    return tens, nodes


def save_checkpoint(map_dir: Path, step: int, graph, opt, stats: dict, state: dict, keep: int = 2) -> Path:
    from safetensors.torch import save as st_save

    d = Path(map_dir) / CKPT_DIR
    d.mkdir(parents=True, exist_ok=True)
    tens, nodes = _node_tensors(graph)
    opt_steps = {}
    for name, st in opt.state.items():
        tens[f"adam/{name}/m"] = st["m"].contiguous()
        tens[f"adam/{name}/v"] = st["v"].contiguous()
        opt_steps[name] = st["step"]
    for name, s in stats.items():
        tens[f"dens/{name}/grad"] = s.grad.contiguous()
        tens[f"dens/{name}/count"] = s.count.contiguous()
    for k, v in tens.items():
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            raise ValueError(f"refusing to checkpoint non-finite tensor {k}")
    blob_path = d / f"step_{step:07d}.safetensors"
    atomic_write_bytes(blob_path, st_save(tens))
    rng = {
        "torch": base64.b64encode(torch.get_rng_state().numpy().tobytes()).decode(),
    }
    doc = {"step": step, "tensors": blob_path.name, "sha256": sha256_file(blob_path), "nodes": nodes,
           "optimizer_steps": opt_steps, "rng": rng, **state}
    jpath = d / f"step_{step:07d}.json"
    atomic_write_json(jpath, doc)
    atomic_write_json(d / "latest.json", {"step": step, "state": jpath.name})
    # Older checkpoints beyond `keep`.
    olds = sorted(d.glob("step_*.json"))[:-keep]
    for o in olds:
        for f in (o, o.with_suffix(".safetensors")):
            f.unlink(missing_ok=True)
    return jpath


def latest_checkpoint(map_dir: Path) -> Path | None:
    """State JSON of the checkpoint `latest.json` points at; if that one is not
    whole, or there is no pointer (a build killed while writing its first
    checkpoint, or while removing them at the end), the newest whole one (a state
    JSON is written after its tensors, so both present means both complete). None
    if there is none; then what is left of the folder is removed, as a fresh
    build would."""
    d = Path(map_dir) / CKPT_DIR
    if not d.is_dir():
        return None
    p = d / "latest.json"
    cands = []
    if p.is_file():
        try:
            cands.append(d / str(json.loads(p.read_text())["state"]))
        except (ValueError, KeyError, TypeError):
            raise InputError("checkpoint pointer is corrupt", p) from None
    for cand in cands + sorted(d.glob("step_*.json"), reverse=True):
        if cand.is_file() and cand.with_suffix(".safetensors").is_file():
            return cand
    import shutil

    shutil.rmtree(d, ignore_errors=True)
    return None


def load_checkpoint(path: Path) -> tuple[dict, dict[str, torch.Tensor]]:
    """(state JSON, tensors), verifying the sha256."""
    from safetensors.torch import load as st_load

    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read checkpoint state ({e})", path) from None
    blob = Path(path).parent / doc["tensors"]
    if not blob.is_file() or sha256_file(blob) != doc["sha256"]:
        raise InputError("checkpoint tensors missing or do not match their sha256", blob)
    return doc, st_load(blob.read_bytes())


def restore_graph(doc: dict, tens: dict[str, torch.Tensor]):
    """Rebuild the SceneGraph saved in a checkpoint."""
    from gsmap.scene.graph import NODE_CLASSES, SceneGraph
    from gsmap.scene.sky import SkyNode

    bg, dyn, sky = None, [], None
    for nd in doc["nodes"]:
        pre = f"node/{nd['name']}/"
        t = {k[len(pre):]: v for k, v in tens.items() if k.startswith(pre)}
        if nd["kind"] == "sky":
            sky = SkyNode.from_store(nd["name"], nd["meta"], t)
            continue
        node = NODE_CLASSES[nd["kind"]].from_store(nd["name"], nd["meta"], t)
        if "pose_delta" in t:
            node._q = t["base_q"].clone()
            node._t = t["base_t"].clone()
            node.pose_delta = t["pose_delta"].clone().requires_grad_(True)
        if nd["kind"] == "background":
            bg = node
        else:
            dyn.append(node)
    return SceneGraph(bg, dyn, sky)


def restore_optimizer(opt, doc: dict, tens: dict[str, torch.Tensor]) -> None:
    for name, step in doc["optimizer_steps"].items():
        if name in opt.params:
            opt.state[name] = {"step": int(step), "m": tens[f"adam/{name}/m"].clone(), "v": tens[f"adam/{name}/v"].clone()}


def restore_rng(doc: dict) -> None:
    raw = base64.b64decode(doc["rng"]["torch"])
    torch.set_rng_state(torch.from_numpy(np.frombuffer(raw, dtype=np.uint8).copy()))
