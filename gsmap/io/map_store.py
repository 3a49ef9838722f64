"""The map store (design §6): MAP/map.json + MAP/nodes/<name>.safetensors + MAP/sky.safetensors.

Tensor layout of the nodes (fixed for the whole team):
- Gaussian nodes (background, rigid, deformable, smpl):
  `means` [N,3] f32, `quats` [N,4] f32 (w,x,y,z), `log_scales` [N,3] f32,
  `opacity_logits` [N] f32, `sh` [N,K,3] f32, K=(deg+1)^2, sh[:,0] the DC term
  (rgb = 0.5 + 0.28209479*dc + ...; standard 3DGS).
- rigid and deformable add `frame_indices` [F] int64, `T_world_obj` [F,4,4] f64
  (box pose per frame) and `visible` [F] uint8; their Gaussians live in the box
  frame. smpl nodes may add the same three. deformable adds `embedding` [E] and
  `mlp.<layer>.weight/bias`; meta describes the architecture ({"mlp": {...}}).
- sky: `cubemap` [6,R,R,3] f32, faces +x,-x,+y,-y,+z,-z in the world frame,
  each face indexed [row, col] with the OpenGL cube-map convention
  (see gsmap.io.cubemap).

Writes are atomic and map.json is written last, so a map.json on disk always
describes node files that were completely written before it.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from gsmap.errors import InputError
from gsmap.io.atomic import atomic_write_all, atomic_write_json
from gsmap.io.safety import safe_child
from gsmap.io.schema import check_schema_version, validate

SCHEMA_VERSION = 1
MANIFEST = "map.json"
GAUSSIAN_TYPES = ("background", "rigid", "deformable", "smpl")
NODE_TYPES = GAUSSIAN_TYPES + ("sky",)
DYNAMIC_TYPES = ("rigid", "deformable", "smpl")
_RESERVED = ("name", "type", "num_gaussians", "file", "sha256")
_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}$")


@dataclass
class NodeData:
    """One node of the scene graph: its tensors (layout above) and JSON-able meta."""

    name: str            # "background", "rigid_car_3", "deformable_pedestrian_7", "smpl_pedestrian_9", "sky"
    type: str            # "background" | "rigid" | "deformable" | "smpl" | "sky"
    tensors: dict[str, torch.Tensor]
    meta: dict = field(default_factory=dict)   # e.g. {"instance_id": 3, "label": "Car", "size": [l, w, h]}

    @property
    def num_gaussians(self) -> int:
        return int(self.tensors["means"].shape[0]) if self.type in GAUSSIAN_TYPES else 0


@dataclass
class MapData:
    root: Path
    manifest: dict
    nodes: dict[str, NodeData]

    def gaussian_nodes(self) -> list[NodeData]:
        """Gaussian nodes, background first, then in manifest order."""
        g = [n for n in self.nodes.values() if n.type in GAUSSIAN_TYPES]
        return sorted(g, key=lambda n: n.type != "background")

    @property
    def sky(self) -> NodeData | None:
        return next((n for n in self.nodes.values() if n.type == "sky"), None)


# ----------------------------------------------------------------------------- tensor checks

def _expect(t: dict, key: str, shape: tuple, dtype: torch.dtype, problems: list[str]) -> None:
    """shape: ints fixed, strings are named dims that must agree across tensors (stored in `dims`)."""
    if key not in t:
        problems.append(f"missing tensor {key!r}")
        return
    x = t[key]
    if x.dtype != dtype:
        problems.append(f"tensor {key!r} has dtype {str(x.dtype).replace('torch.', '')}, expected {str(dtype).replace('torch.', '')}")
    if x.dim() != len(shape):
        problems.append(f"tensor {key!r} has shape {list(x.shape)}, expected {len(shape)} dims {list(shape)}")
        return
    dims = t.setdefault("__dims__", {})  # type: ignore[arg-type]
    for got, want in zip(x.shape, shape):
        if isinstance(want, int):
            if got != want:
                problems.append(f"tensor {key!r} has shape {list(x.shape)}, expected {list(shape)}")
                return
        elif dims.setdefault(want, got) != got:
            problems.append(f"tensor {key!r} has shape {list(x.shape)}: {want}={got} disagrees with {want}={dims[want]} of the other tensors")
            return


def check_node_tensors(node_type: str, tensors: dict[str, torch.Tensor]) -> list[str]:
    """Problems with a node's tensors (empty list: fine). Names, shapes, dtypes, finiteness."""
    if node_type not in NODE_TYPES:
        return [f"unknown node type {node_type!r}"]
    t: dict = dict(tensors)
    p: list[str] = []
    if node_type == "sky":
        _expect(t, "cubemap", (6, "R", "R", 3), torch.float32, p)
    else:
        _expect(t, "means", ("N", 3), torch.float32, p)
        _expect(t, "quats", ("N", 4), torch.float32, p)
        _expect(t, "log_scales", ("N", 3), torch.float32, p)
        _expect(t, "opacity_logits", ("N",), torch.float32, p)
        _expect(t, "sh", ("N", "K", 3), torch.float32, p)
        K = t.get("__dims__", {}).get("K")
        if K is not None and K not in (1, 4, 9, 16):
            p.append(f"tensor 'sh' has K={K} coefficients; expected (deg+1)^2 for degree 0..3")
        if node_type in ("rigid", "deformable") or (node_type == "smpl" and "frame_indices" in t):
            _expect(t, "frame_indices", ("F",), torch.int64, p)
            _expect(t, "T_world_obj", ("F", 4, 4), torch.float64, p)
            _expect(t, "visible", ("F",), torch.uint8, p)
        if node_type == "deformable":
            if "embedding" not in t:
                p.append("missing tensor 'embedding'")
            elif t["embedding"].dim() != 1:
                p.append(f"tensor 'embedding' has shape {list(t['embedding'].shape)}, expected [E]")
    for k, x in tensors.items():
        if not isinstance(x, torch.Tensor):
            p.append(f"{k!r} is not a tensor")
        # a finite sum implies finite entries (NaN/inf propagate); full check only if not
        elif x.is_floating_point() and x.numel() and not bool(torch.isfinite(x.sum())) and not bool(torch.isfinite(x).all()):
            p.append(f"tensor {k!r} contains NaN or inf")
    return p


# ----------------------------------------------------------------------------- save

def node_file(node: NodeData) -> str:
    return "sky.safetensors" if node.type == "sky" else f"nodes/{node.name}.safetensors"


def _version() -> str:
    import gsmap

    return gsmap.__version__


def save_map(map_dir: str | Path, manifest: dict, nodes: list[NodeData]) -> Path:
    """Write a map: node tensors first, map.json last, every file atomically.

    `manifest` holds the map-level fields (source, camera, world_origin, init,
    config, metrics, optionally trajectory); this fills `nodes` (one entry per
    node: name, type, meta keys, num_gaussians, file, sha256), `schema_version`,
    `gsmap_version` and `created` (if absent) and validates the result against
    schemas/map.schema.json. Raises ValueError for bad node data (a programming
    error of the caller) and InputError if the manifest does not validate.
    Returns the path of map.json.
    """
    root = Path(map_dir)
    names = set()
    for n in nodes:
        if not _NAME_RE.match(n.name) or ".." in n.name:
            raise ValueError(f"node name {n.name!r} is not a safe file name")
        if n.name in names:
            raise ValueError(f"duplicate node name {n.name!r}")
        names.add(n.name)
        bad = check_node_tensors(n.type, n.tensors)
        if bad:
            raise ValueError(f"node {n.name!r}: " + "; ".join(bad))
        clash = set(n.meta) & set(_RESERVED)
        if clash:
            raise ValueError(f"node {n.name!r}: meta keys {sorted(clash)} are reserved")
    if sum(n.type == "sky" for n in nodes) > 1:
        raise ValueError("at most one sky node")

    import hashlib

    from safetensors.torch import save as st_save

    # Serialise and hash everything first, validate, and only then write: a bad
    # manifest leaves the folder untouched.
    blobs: list[tuple[str, bytes]] = []
    entries = []
    for n in nodes:
        rel = node_file(n)
        tensors = {k: v.detach().cpu().contiguous() for k, v in n.tensors.items()}
        blob = st_save(tensors, metadata={"gsmap_node": n.name, "gsmap_type": n.type})
        blobs.append((rel, blob))
        entries.append({"name": n.name, "type": n.type, **json.loads(json.dumps(n.meta, allow_nan=False)),
                        "num_gaussians": n.num_gaussians, "file": rel, "sha256": hashlib.sha256(blob).hexdigest()})

    out = dict(manifest)
    out["schema_version"] = SCHEMA_VERSION
    out["gsmap_version"] = _version()
    out.setdefault("created", datetime.now(timezone.utc).isoformat(timespec="seconds"))
    out["nodes"] = entries
    validate(out, "map", root / MANIFEST)
    # All node files staged before any is replaced: a full disk leaves an existing map whole.
    atomic_write_all([(root / rel, blob) for rel, blob in blobs])
    atomic_write_json(root / MANIFEST, out)
    _remove_stale_nodes(root, {e["file"] for e in entries})
    return root / MANIFEST


def _remove_stale_nodes(root: Path, keep: set[str]) -> None:
    """Node files of an earlier save that the new map.json no longer names."""
    ndir = root / "nodes"
    if ndir.is_dir() and not ndir.is_symlink():
        for f in ndir.glob("*.safetensors"):
            if f"nodes/{f.name}" not in keep and f.is_file() and not f.is_symlink():
                f.unlink()


# ----------------------------------------------------------------------------- load

def _no_constant(name: str):
    raise ValueError(f"{name} is not allowed in a manifest")


def read_manifest(map_dir: str | Path) -> dict:
    """Parse and validate MAP/map.json (schema version first, then the schema)."""
    root = Path(map_dir)
    mpath = root / MANIFEST
    if not root.is_dir():
        raise InputError("map folder not found", root)
    if mpath.is_symlink() and not mpath.resolve().is_relative_to(root.resolve()):
        raise InputError("map.json is a symlink out of the map folder", mpath)
    if not mpath.is_file():
        raise InputError("not a gsmap map: map.json is missing", root, hint="build one with `gsmap build`")
    try:
        manifest = json.loads(mpath.read_bytes().decode("utf-8"), parse_constant=_no_constant)
    except OSError as e:
        raise InputError(f"cannot read map.json ({e.strerror or e})", mpath) from None
    except UnicodeDecodeError:
        raise InputError("map.json is not UTF-8 text", mpath) from None
    except json.JSONDecodeError as e:
        raise InputError(f"map.json is not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})", mpath) from None
    except RecursionError:
        raise InputError("map.json is nested too deeply", mpath) from None
    except ValueError as e:  # NaN / Infinity constants
        raise InputError(f"map.json is not valid JSON ({e})", mpath) from None
    check_schema_version(manifest, SCHEMA_VERSION, mpath)
    validate(manifest, "map", mpath)
    seen = set()
    for i, e in enumerate(manifest["nodes"]):
        if e["name"] in seen:
            raise InputError(f"duplicate node name {e['name']!r} at $.nodes[{i}]", mpath)
        seen.add(e["name"])
    return manifest


def _load_node(root: Path, entry: dict, mpath: Path, verify: bool) -> NodeData:
    from safetensors.torch import load as st_load

    rel = entry["file"]
    path = safe_child(root, rel, manifest=mpath)
    if not path.is_file():
        raise InputError(f"node file {rel!r} is not a regular file", mpath)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(f"cannot read node file ({e.strerror or e})", path) from None
    if verify:
        import hashlib

        if hashlib.sha256(data).hexdigest() != entry["sha256"]:
            raise InputError(f"sha256 of {rel} does not match map.json (file changed or corrupted)", path)
    try:
        tensors = st_load(data)
    except Exception as e:
        raise InputError(f"not a readable safetensors file, truncated or corrupted ({str(e).splitlines()[0][:120]})", path) from None
    problems = check_node_tensors(entry["type"], tensors)
    if problems:
        raise InputError(f"node {entry['name']!r}: {problems[0]}", path)
    node = NodeData(entry["name"], entry["type"], tensors, {k: v for k, v in entry.items() if k not in _RESERVED})
    if node.num_gaussians != entry["num_gaussians"]:
        raise InputError(f"node {entry['name']!r} holds {node.num_gaussians} Gaussians, map.json says {entry['num_gaussians']}", path)
    return node


def load_map(map_dir: str | Path, *, verify: bool = True) -> MapData:
    """Read a map, refusing (InputError naming the file) anything malformed or hostile:
    missing or invalid map.json, a schema version from the future, file paths
    with '..', absolute paths or symlinks out of the folder, sha256 mismatches
    (if `verify`), truncated safetensors, wrong tensor names/shapes/dtypes, NaN/inf.
    """
    root = Path(map_dir)
    manifest = read_manifest(root)
    mpath = root / MANIFEST
    nodes = {e["name"]: _load_node(root, e, mpath, verify) for e in manifest["nodes"]}
    return MapData(root=root, manifest=manifest, nodes=nodes)


def summarize_map(map_dir: str | Path) -> dict:
    """What a map holds, for `gsmap info MAP` (reads map.json and anchors.json only)."""
    root = Path(map_dir)
    m = read_manifest(root)
    counts: dict[str, int] = {}
    gauss: dict[str, int] = {}
    for e in m["nodes"]:
        counts[e["type"]] = counts.get(e["type"], 0) + 1
        gauss[e["type"]] = gauss.get(e["type"], 0) + int(e["num_gaussians"])
    src = m["source"]
    out = {
        "map": str(root),
        "schema_version": m["schema_version"],
        "gsmap_version": m["gsmap_version"],
        "created": m["created"],
        "source": {"path": src["path"], "layout": src["layout"]},
        "frames": {"used": len(src["frames_used"]), "holdout": len(src["holdout"]),
                   "range": [min(src["frames_used"]), max(src["frames_used"])] if src["frames_used"] else None},
        "camera": m["camera"],
        "init": m["init"],
        "nodes": [{"name": e["name"], "type": e["type"], "num_gaussians": e["num_gaussians"]} for e in m["nodes"]],
        "node_counts": counts,
        "gaussians": {"total": sum(gauss.values()), **gauss},
        "metrics": m["metrics"],
        "anchors": None,
    }
    apath = root / "anchors" / "anchors.json"
    if apath.exists() or apath.is_symlink():
        apath = safe_child(root, "anchors/anchors.json", manifest=apath)
        try:
            a = json.loads(apath.read_text(encoding="utf-8"), parse_constant=_no_constant)
        except (ValueError, UnicodeDecodeError, OSError, RecursionError) as e:
            raise InputError(f"anchors.json is not valid JSON ({e})", apath) from None
        entries = a.get("anchors", []) if isinstance(a, dict) else []
        feats = a.get("features", {}) if isinstance(a, dict) else {}
        index = a.get("index") if isinstance(a, dict) else None
        out["anchors"] = {
            "count": len(entries) if isinstance(entries, list) else 0,
            "extractors": sorted(feats) if isinstance(feats, dict) else list(feats) if isinstance(feats, list) else [],
            "index": sorted(index) if isinstance(index, dict) else index,   # descriptor names
            "default_extractor": a.get("default_extractor") if isinstance(a, dict) else None,
            "default_descriptor": a.get("default_descriptor") if isinstance(a, dict) else None,
        }
    return out


# ----------------------------------------------------------------------------- composition

def quat_multiply(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Hamilton product of (w,x,y,z) quaternions, broadcasting [...,4]."""
    w1, x1, y1, z1 = q1.unbind(-1)
    w2, x2, y2, z2 = q2.unbind(-1)
    return torch.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], dim=-1)


def node_pose_at(node: NodeData, frame: int) -> np.ndarray | None:
    """T_world_obj [4,4] of a dynamic node at `frame`: the stored pose, slerp/lerp
    between the two neighbouring stored frames, or None outside its track or
    when it is not visible at that frame."""
    from gsmap.geometry import interpolate_T

    t = node.tensors
    if "frame_indices" not in t:
        return None
    fi = t["frame_indices"].numpy()
    T = t["T_world_obj"].numpy()
    vis = t["visible"].numpy()
    hit = np.nonzero(fi == frame)[0]
    if len(hit):
        i = int(hit[0])
        return T[i].copy() if vis[i] else None
    order = np.argsort(fi)
    fs = fi[order]
    j = int(np.searchsorted(fs, frame))
    if j == 0 or j == len(fs):
        return None
    i0, i1 = order[j - 1], order[j]
    if not (vis[i0] and vis[i1]):
        return None
    a = (frame - fs[j - 1]) / (fs[j] - fs[j - 1])
    return interpolate_T(T[i0], T[i1], float(a))


# A deformation evaluator turns a node into its world-space Gaussians at a frame:
# (node, frame) -> dict with at least means [N,3] and quats [N,4] (w,x,y,z) in the
# world frame, optionally log_scales/opacity_logits/sh, or None if the node is
# absent at that frame. gsmap.scene registers one per node type
# (register_evaluator("deformable", fn)); without one, load_gaussians moves the
# canonical Gaussians by the box pose. In an `evaluators` argument, a type mapped
# to None means "box pose only" even if one is registered.
DeformEvaluator = Callable[[NodeData, int], "dict[str, torch.Tensor] | None"]
_EVALUATORS: dict[str, DeformEvaluator] = {}


def register_evaluator(node_type: str, fn: DeformEvaluator) -> None:
    if node_type not in ("deformable", "smpl"):
        raise ValueError(f"evaluators are for deformable and smpl nodes, not {node_type!r}")
    _EVALUATORS[node_type] = fn


def default_evaluator(node_type: str) -> DeformEvaluator | None:
    """The evaluator registered for deformable/smpl nodes; imports gsmap.scene (which
    registers its deformation MLP and skinning) on first use if it is installed."""
    if node_type not in ("deformable", "smpl"):
        return None
    if node_type not in _EVALUATORS and not _EVALUATORS.get("__tried_scene__"):
        _EVALUATORS["__tried_scene__"] = True  # type: ignore[assignment]
        try:
            import gsmap.scene.graph  # noqa: F401  (registers on import)
        except Exception:  # scene missing or broken: fall back to the box pose, said in load_gaussians' doc
            pass
    return _EVALUATORS.get(node_type)


def rigid_to_world(node: NodeData, T_world_obj: np.ndarray, *, rotate_sh_coeffs: bool = True) -> dict[str, torch.Tensor]:
    """A node's box-frame parameters moved by T_world_obj [4,4]: means, quats, log_scales,
    opacity_logits, sh (SH rotated with the box, so view-dependent colour follows it)."""
    from gsmap.geometry import rotmat_to_quat
    from gsmap.io.sh import rotate_sh

    t = node.tensors
    R = T_world_obj[:3, :3]
    Rt = torch.from_numpy(R).float()
    tt = torch.from_numpy(T_world_obj[:3, 3]).float()
    q = torch.from_numpy(rotmat_to_quat(R)).float()
    return {
        "means": t["means"] @ Rt.T + tt,
        "quats": quat_multiply(q.expand_as(t["quats"]), t["quats"]),
        "log_scales": t["log_scales"],
        "opacity_logits": t["opacity_logits"],
        "sh": rotate_sh(t["sh"], R) if rotate_sh_coeffs else t["sh"],
    }


def node_params_at(node: NodeData, frame: int | None, evaluators: dict[str, DeformEvaluator] | None = None
                   ) -> dict[str, torch.Tensor] | None:
    """Raw world-space parameters (means, quats, log_scales, opacity_logits, sh) of one
    Gaussian node at `frame` (background: as stored, bit for bit), or None if absent."""
    if node.type == "background":
        return {k: node.tensors[k] for k in ("means", "quats", "log_scales", "opacity_logits", "sh")}
    if frame is None:
        raise ValueError("dynamic nodes need a frame")
    evaluators = evaluators or {}
    ev = evaluators[node.type] if node.type in evaluators else default_evaluator(node.type)
    if ev is not None:
        try:
            out = ev(node, frame)
        except (KeyError, ValueError, TypeError, RuntimeError, IndexError) as e:
            # a node whose meta or weights do not fit its evaluator is bad input, not a crash
            raise InputError(f"node {node.name!r} cannot be deformed at frame {frame} "
                             f"({type(e).__name__}: {str(e)[:120]})") from None
        if out is None:
            return None
        base = {k: node.tensors[k] for k in ("log_scales", "opacity_logits", "sh")}
        if "sh" not in out:
            # SH live in the node (box) frame, as gsmap.scene evaluates them: rotate with the box
            T = node_pose_at(node, frame)
            if T is not None:
                from gsmap.io.sh import rotate_sh

                base["sh"] = rotate_sh(base["sh"], T[:3, :3])
        return {**base, **out}
    T = node_pose_at(node, frame)
    if T is None:
        return None
    return rigid_to_world(node, T)


def compose_params(map_data: MapData, *, frame: int | None = None, static: bool = True,
                   evaluators: dict[str, DeformEvaluator] | None = None) -> dict[str, torch.Tensor]:
    """Concatenated raw world-space parameters of the background (and, unless
    `static`, every dynamic node present at `frame`). SH padded with zeros to the
    largest K among the nodes. Keys: means, quats, log_scales, opacity_logits, sh."""
    if not static and frame is None:
        raise ValueError("frame is required when static=False")
    parts = []
    for n in map_data.gaussian_nodes():
        if n.type != "background" and static:
            continue
        p = node_params_at(n, frame, evaluators)
        if p is not None:
            parts.append(p)
    if not parts:
        return {"means": torch.zeros(0, 3), "quats": torch.zeros(0, 4), "log_scales": torch.zeros(0, 3),
                "opacity_logits": torch.zeros(0), "sh": torch.zeros(0, 1, 3)}
    K = max(p["sh"].shape[1] for p in parts)
    out = {k: torch.cat([p[k] for p in parts]) for k in ("means", "quats", "log_scales", "opacity_logits")}
    out["sh"] = torch.cat([torch.nn.functional.pad(p["sh"], (0, 0, 0, K - p["sh"].shape[1])) for p in parts])
    return out


def load_gaussians(map_data: MapData, *, frame: int | None = None, static: bool = True,
                   evaluators: dict[str, DeformEvaluator] | None = None) -> dict[str, torch.Tensor]:
    """World-space Gaussians ready for `gsmap.render.Gaussians(**...)`:
    means [N,3], quats [N,4] (w,x,y,z, unit), scales [N,3] (linear), opacities [N]
    in (0,1), sh [N,K,3].

    `static=True`: background only. Otherwise also the dynamic nodes present and
    visible at `frame`: rigid nodes moved by T_world_obj (interpolated between
    stored frames); deformable and smpl nodes through the evaluator registered
    for their type (gsmap.scene plugs its deformation MLP / skinning in with
    `register_evaluator`, or pass `evaluators`); WITHOUT an evaluator their stored
    canonical Gaussians are moved rigidly by the box pose (no deformation).
    """
    p = compose_params(map_data, frame=frame, static=static, evaluators=evaluators)
    q = p["quats"]
    return {
        "means": p["means"],
        "quats": q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12),
        "scales": p["log_scales"].exp(),
        "opacities": torch.sigmoid(p["opacity_logits"]),
        "sh": p["sh"],
    }


def frame_range(manifest: dict, nodes: dict[str, NodeData] | None = None) -> tuple[int, int] | None:
    """(first, last) frame index the map covers: frames used, trajectory and node tracks."""
    fs = list(manifest["source"]["frames_used"]) + list(manifest["source"]["holdout"])
    fs += list(manifest.get("trajectory_frames", []))
    if nodes:
        for n in nodes.values():
            if "frame_indices" in n.tensors and n.tensors["frame_indices"].numel():
                fs += [int(n.tensors["frame_indices"].min()), int(n.tensors["frame_indices"].max())]
    if not fs and manifest.get("trajectory"):
        fs = [0, len(manifest["trajectory"]) - 1]
    return (min(fs), max(fs)) if fs else None


def new_manifest(*, source: dict, camera: dict | None, world_origin: dict, init: str,
                 config: dict | None = None, metrics: dict | None = None, **extra) -> dict:
    """The map-level fields of a manifest (save_map fills the rest)."""
    return {"source": source, "camera": camera, "world_origin": world_origin, "init": init,
            "config": config or {}, "metrics": metrics or {}, **extra}

