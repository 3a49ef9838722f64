"""Standard 3DGS PLY (binary little endian), as written by the original 3DGS code.

Per vertex: x y z, nx ny nz (zeros), f_dc_0..2, f_rest_0..3(K-1)-1 in
channel-major order (all rest coefficients of R, then G, then B), opacity
(logit), scale_0..2 (log), rot_0..3 (w, x, y, z, not normalised).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from gsmap.errors import InputError, WriteError
from gsmap.io.atomic import atomic_path

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "<i2", "int16": "<i2",
              "ushort": "<u2", "uint16": "<u2", "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4",
              "float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8"}
_BASE = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
_TAIL = ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
_REQUIRED = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2"] + _TAIL
MAX_HEADER = 1 << 16


def ply_property_names(K: int) -> list[str]:
    return _BASE + [f"f_rest_{i}" for i in range(3 * (K - 1))] + _TAIL


def write_gaussians_ply(out: str | Path, params: dict[str, torch.Tensor]) -> Path:
    """Raw parameters (means [N,3], quats [N,4] wxyz, log_scales [N,3], opacity_logits [N],
    sh [N,K,3]) -> 3DGS PLY, atomically."""
    means = params["means"].detach().cpu().numpy().astype(np.float32, copy=False)
    N = means.shape[0]
    sh = params["sh"].detach().cpu().numpy().astype(np.float32, copy=False)
    K = sh.shape[1]
    names = ply_property_names(K)
    arr = np.empty(N, dtype=[(n, "<f4") for n in names])
    flat = arr.view("<f4").reshape(N, len(names))  # one contiguous [N, P] float block
    flat[:, 0:3] = means
    flat[:, 3:6] = 0.0
    flat[:, 6:9] = sh[:, 0, :]
    # channel-major rest: [N, K-1, 3] -> [N, 3, K-1] -> [N, 3(K-1)]
    flat[:, 9:9 + 3 * (K - 1)] = sh[:, 1:, :].transpose(0, 2, 1).reshape(N, -1)
    o = 9 + 3 * (K - 1)
    flat[:, o] = params["opacity_logits"].detach().cpu().numpy()
    flat[:, o + 1:o + 4] = params["log_scales"].detach().cpu().numpy()
    flat[:, o + 4:o + 8] = params["quats"].detach().cpu().numpy()
    header = "ply\nformat binary_little_endian 1.0\n" f"element vertex {N}\n"
    header += "".join(f"property float {n}\n" for n in names) + "end_header\n"
    if Path(out).is_dir():
        raise InputError("output is a folder; give a .ply file name", out)
    try:
        with atomic_path(out) as tmp:
            with open(tmp, "wb") as fh:
                fh.write(header.encode("ascii"))
                fh.write(arr.tobytes())
    except (OSError, WriteError) as e:
        raise InputError(f"cannot write the PLY ({e.strerror or e})", out) from None
    return Path(out)


def _parse_header(fh, path: Path) -> tuple[str, list[tuple[str, int, list[tuple[str, str]]]]]:
    first = fh.readline(64)
    if first.strip() != b"ply":
        raise InputError("not a PLY file (no 'ply' magic line)", path)
    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    total = len(first)
    while True:
        line = fh.readline(1024)
        total += len(line)
        if not line or total > MAX_HEADER:
            raise InputError("PLY header has no end_header line", path)
        try:
            tok = line.decode("ascii").split()
        except UnicodeDecodeError:
            raise InputError("PLY header is not ASCII", path) from None
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "end_header":
            break
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) == 3:
            try:
                cnt = int(tok[2])
            except ValueError:
                raise InputError(f"PLY element count {tok[2]!r} is not an integer", path) from None
            if cnt < 0:
                raise InputError(f"PLY element count {cnt} is negative", path)
            elements.append((tok[1], cnt, []))
        elif tok[0] == "property" and elements:
            if len(tok) == 3 and tok[1] in _PLY_TYPES:
                elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]]))
            elif tok[1] == "list":
                raise InputError(f"PLY list property {' '.join(tok[2:])!r} is not supported in a Gaussian PLY", path)
            else:
                raise InputError(f"bad PLY property line {line.decode('ascii').strip()!r}", path)
        else:
            raise InputError(f"bad PLY header line {line.decode('ascii', 'replace').strip()!r}", path)
    if fmt != "binary_little_endian":
        raise InputError(f"PLY format {fmt!r} is not supported; expected binary_little_endian (as 3DGS writes)", path)
    return fmt, elements


def read_gaussians_ply(ply_path: str | Path) -> dict[str, torch.Tensor]:
    """3DGS PLY -> raw parameters (float32): means, quats (wxyz), log_scales, opacity_logits, sh [N,K,3]."""
    path = Path(ply_path)
    if not path.is_file():
        raise InputError("PLY file not found", path)
    size = path.stat().st_size
    with open(path, "rb") as fh:
        _, elements = _parse_header(fh, path)
        start = fh.tell()
    if not elements or elements[0][0] != "vertex":
        raise InputError("PLY has no leading 'vertex' element", path)
    _, N, props = elements[0]
    names = [n for n, _ in props]
    if len(set(names)) != len(names):
        raise InputError("PLY vertex element repeats a property name", path)
    missing = [n for n in _REQUIRED if n not in names]
    if missing:
        raise InputError(f"PLY vertex element lacks propert{'y' if len(missing) == 1 else 'ies'} "
                         f"{', '.join(missing)}; not a 3DGS Gaussian PLY", path)
    n_rest = sum(n.startswith("f_rest_") for n in names)
    K = n_rest // 3 + 1
    if n_rest % 3 or K not in (1, 4, 9, 16) or any(f"f_rest_{i}" not in names for i in range(n_rest)):
        raise InputError(f"PLY has {n_rest} f_rest_* properties; expected f_rest_0..{{0,9,24,45}}-1 (SH degree 0..3)", path)
    dtype = np.dtype([(n, t) for n, t in props])
    need = start + N * dtype.itemsize
    if size < need:
        raise InputError(f"PLY is truncated: {N} vertices need {need} bytes, file has {size}", path)
    arr = np.fromfile(path, dtype=dtype, count=N, offset=start)

    def cols(keys):
        return np.stack([arr[k].astype(np.float32) for k in keys], axis=1) if N else np.zeros((0, len(keys)), np.float32)

    means = cols(["x", "y", "z"])
    dc = cols(["f_dc_0", "f_dc_1", "f_dc_2"])
    rest = cols([f"f_rest_{i}" for i in range(n_rest)]).reshape(N, 3, K - 1).transpose(0, 2, 1)
    sh = np.concatenate([dc[:, None, :], rest], axis=1)
    out = {
        "means": torch.from_numpy(np.ascontiguousarray(means)),
        "quats": torch.from_numpy(cols(["rot_0", "rot_1", "rot_2", "rot_3"])),
        "log_scales": torch.from_numpy(cols(["scale_0", "scale_1", "scale_2"])),
        "opacity_logits": torch.from_numpy(np.ascontiguousarray(arr["opacity"].astype(np.float32))),
        "sh": torch.from_numpy(np.ascontiguousarray(sh)),
    }
    for k, v in out.items():
        if v.numel() and not bool(torch.isfinite(v).all()):
            raise InputError(f"PLY property values for {k} contain NaN or inf", path)
    return out


def export_ply(map_dir: str | Path, out: str | Path, *, frame: int | None = None, static: bool = True) -> Path:
    """A map's Gaussians (background; with `frame` and static=False also the dynamic
    nodes baked at that frame) -> standard 3DGS PLY."""
    from gsmap.io.map_store import compose_params, load_map

    m = load_map(map_dir)
    params = compose_params(m, frame=frame, static=static)
    return write_gaussians_ply(out, params)


def import_ply(ply_path: str | Path, map_dir: str | Path, *, like: str | Path | None = None) -> Path:
    """A splat PLY trained elsewhere -> a background-only map (init "ply").

    `like`: an existing map whose camera, world origin and trajectory are copied
    (so anchors can be baked for the imported cloud); otherwise camera is null.
    Returns map.json's path.
    """
    from gsmap.io.map_store import NodeData, new_manifest, read_manifest, save_map

    ply_path = Path(ply_path)
    params = read_gaussians_ply(ply_path)
    extra: dict = {}
    camera = None
    origin = {"gnss": None, "frame": "as in the PLY"}
    frames: list[int] = []
    if like is not None:
        ref = read_manifest(like)
        camera, origin = ref["camera"], ref["world_origin"]
        frames = ref["source"]["frames_used"]
        for k in ("trajectory", "trajectory_frames"):
            if k in ref:
                extra[k] = ref[k]
    man = new_manifest(source={"path": str(ply_path.resolve()), "layout": "ply", "frames_used": frames, "holdout": []},
                       camera=camera, world_origin=origin, init="ply", config={}, metrics={}, **extra)
    return save_map(map_dir, man, [NodeData("background", "background", params, {})])
