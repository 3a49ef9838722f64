"""OpenUSD export of a map (usd-core >= 26 for UsdVol.ParticleField3DGaussianSplat).

Stage layout (metersPerUnit 1, upAxis Y, 10 time codes per second, time code =
KITTI frame index):
  /Map                      Xform; its transform diag(1,-1,-1) turns the map
                            world (KITTI camera-2 frame: x right, y down, z
                            forward) into USD's Y-up, so the road lies flat.
                            Everything below is in gsmap world coordinates.
  /Map/Background           ParticleField3DGaussianSplat
  /Map/Rigid/<Label>_<id>   Xform (translate + orient, time-sampled from
                            T_world_obj; visibility time-sampled) with the
                            box-frame splat prim `Gaussians` below it
  /Map/Dynamic/<name>       deformable/smpl splat prims, positions and
                            orientations (and SH) time-sampled in world frame
  /Map/Anchors/<name>       UsdGeom.Camera per anchor (OpenCV -> USD camera)
  /Map/Trajectory           BasisCurves through the camera centres
  /Map/Points/...           (--points) coloured UsdGeom.Points preview
  /Sky                      DomeLight with a lat-long EXR made from the cube map
Quaternions: gsmap stores (w,x,y,z); Vt.QuatfArray's memory order is
(x,y,z,w), so arrays are reordered explicitly. Opacities are written linear
(sigmoid of the logits), scales linear (exp of the log scales), SH grouped per
particle (N contiguous coefficients, DC first), as the schema asks.
"""
from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from gsmap.errors import InputError

FPS = 10.0
FLIP = np.diag([1.0, -1.0, -1.0, 1.0])          # T_usd_world: gsmap world -> Y-up stage
CV_TO_USD_CAM = np.diag([1.0, -1.0, -1.0, 1.0])  # T_cvcam_usdcam: USD camera looks down -Z, +Y up
MM_PER_PIXEL_DEFAULT = 0.01                      # aperture units per pixel (only ratios matter)


def _gf_matrix(T: np.ndarray):
    """Column-vector 4x4 (gsmap) -> Gf.Matrix4d (USD uses row vectors: transpose)."""
    from pxr import Gf

    return Gf.Matrix4d(*np.asarray(T, dtype=np.float64).T.ravel().tolist())


def usd_matrix_to_T(m) -> np.ndarray:
    """Gf.Matrix4d -> column-vector 4x4 numpy."""
    return np.array(m, dtype=np.float64).T


def camera_from_K(K: np.ndarray, width: int, height: int, mm_per_pixel: float = MM_PER_PIXEL_DEFAULT) -> dict:
    """UsdGeom.Camera attributes reproducing gsmap's projection (pixel centres at
    integers: the image spans u in [-0.5, W-0.5]). USD has one focal length, so
    fy != fx is folded into the vertical aperture.
    Returns focalLength, horizontalAperture, verticalAperture, horizontalApertureOffset,
    verticalApertureOffset."""
    K = np.asarray(K, dtype=np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    s = mm_per_pixel
    return {
        "focalLength": fx * s,
        "horizontalAperture": width * s,
        "verticalAperture": height * s * fx / fy,
        "horizontalApertureOffset": ((width - 1) / 2.0 - cx) * s,
        "verticalApertureOffset": (cy - (height - 1) / 2.0) * s * fx / fy,
    }


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(q_wxyz)[:, [1, 2, 3, 0]])


def _splat_arrays(p: dict[str, torch.Tensor], half: bool) -> dict[str, np.ndarray]:
    """Raw params -> what the splat schema stores (linear scales and opacities, xyzw quats)."""
    dt = np.float16 if half else np.float32
    return {
        "positions": p["means"].detach().cpu().numpy().astype(dt, copy=False),
        "orientations": _xyzw(p["quats"].detach().cpu().numpy()).astype(dt, copy=False),
        "scales": torch.exp(p["log_scales"]).detach().cpu().numpy().astype(dt, copy=False),
        "opacities": torch.sigmoid(p["opacity_logits"]).detach().cpu().numpy().astype(dt, copy=False),
        "sh": np.ascontiguousarray(p["sh"].detach().cpu().numpy().reshape(-1, 3)).astype(dt, copy=False),
        "deg": int(round(np.sqrt(p["sh"].shape[1]))) - 1,
    }


def _set(attr, value, time=None):
    from pxr import Usd

    attr.Set(value, Usd.TimeCode(time) if time is not None else Usd.TimeCode.Default())


def _define_splat(stage, path: str, a: dict, half: bool):
    """A ParticleField3DGaussianSplat prim with the arrays `a` (from _splat_arrays)."""
    from pxr import UsdVol, Vt

    sp = UsdVol.ParticleField3DGaussianSplat.Define(stage, path)
    if half:
        sp.CreatePositionshAttr().Set(Vt.Vec3hArray.FromNumpy(a["positions"]))
        sp.CreateOrientationshAttr().Set(Vt.QuathArray.FromNumpy(a["orientations"]))
        sp.CreateScaleshAttr().Set(Vt.Vec3hArray.FromNumpy(a["scales"]))
        sp.CreateOpacitieshAttr().Set(Vt.HalfArray.FromNumpy(a["opacities"]))
        sp.CreateRadianceSphericalHarmonicsCoefficientshAttr().Set(Vt.Vec3hArray.FromNumpy(a["sh"]))
    else:
        sp.CreatePositionsAttr().Set(Vt.Vec3fArray.FromNumpy(a["positions"]))
        sp.CreateOrientationsAttr().Set(Vt.QuatfArray.FromNumpy(a["orientations"]))
        sp.CreateScalesAttr().Set(Vt.Vec3fArray.FromNumpy(a["scales"]))
        sp.CreateOpacitiesAttr().Set(Vt.FloatArray.FromNumpy(a["opacities"]))
        sp.CreateRadianceSphericalHarmonicsCoefficientsAttr().Set(Vt.Vec3fArray.FromNumpy(a["sh"]))
    sp.CreateRadianceSphericalHarmonicsDegreeAttr().Set(a["deg"])
    pos = a["positions"].astype(np.float32, copy=False)
    if len(pos):
        # 3 sigma of the largest axis bounds each Gaussian's support
        r = 3.0 * a["scales"].astype(np.float32, copy=False).max(axis=1, keepdims=True)
        lo, hi = (pos - r).min(axis=0), (pos + r).max(axis=0)
        sp.CreateExtentAttr().Set(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
    return sp


def _define_points(stage, path: str, p: dict[str, torch.Tensor]):
    from pxr import UsdGeom, Vt

    from gsmap.io.sh import sh_to_rgb

    pts = UsdGeom.Points.Define(stage, path)
    pts.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(p["means"].numpy().astype(np.float32)))
    rgb = sh_to_rgb(p["sh"]).numpy().astype(np.float32)
    pv = pts.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex)
    pv.Set(Vt.Vec3fArray.FromNumpy(rgb))
    widths = (2.0 * torch.exp(p["log_scales"]).max(dim=1).values).clamp(0.005, 0.5).numpy().astype(np.float32)
    pts.CreateWidthsAttr().Set(Vt.FloatArray.FromNumpy(widths))
    pts.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    return pts


def _prim_name(s: str) -> str:
    from pxr import Tf

    return Tf.MakeValidIdentifier(s)


def _parse_frames(frames: tuple[int, int] | None, full: tuple[int, int] | None) -> tuple[int, int]:
    """Half-open [A, B) like Python slices -> inclusive (first, last) time codes."""
    if frames is None:
        return full if full is not None else (0, 0)
    a, b = frames
    if b <= a:
        raise InputError(f"--frames {a}:{b} is empty")
    return a, b - 1


def _read_anchors(root: Path) -> list[dict]:
    from gsmap.io.safety import safe_child

    apath = root / "anchors" / "anchors.json"
    if not apath.exists():
        return []
    apath = safe_child(root, "anchors/anchors.json")
    try:
        a = json.loads(apath.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"anchors.json is not valid JSON ({e})", apath) from None
    out = []
    for i, e in enumerate(a.get("anchors", []) if isinstance(a, dict) else []):
        try:
            T = np.asarray(e["T_world_cam"], dtype=np.float64).reshape(4, 4)
            K = np.asarray(e["K"], dtype=np.float64).reshape(3, 3)
            out.append({"name": str(e["name"]), "T_world_cam": T, "K": K,
                        "width": int(e["width"]), "height": int(e["height"])})
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(f"anchor $.anchors[{i}] lacks a valid name/T_world_cam/K/width/height ({err})", apath) from None
        if not (np.isfinite(T).all() and np.isfinite(K).all()):
            raise InputError(f"anchor $.anchors[{i}] has NaN or inf", apath)
    return out


def _write_latlong_exr(path: Path, img: np.ndarray) -> None:
    import OpenEXR

    from gsmap.io.atomic import atomic_path

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp:
        with OpenEXR.File(header, {"RGB": np.ascontiguousarray(img[..., :3].astype(np.float32))}) as f:
            f.write(str(tmp))


def export_usd(map_dir: str | Path, out: str | Path, *, frames: tuple[int, int] | None = None,
               half: bool = False, points: bool = False, evaluators: dict | None = None,
               sky_height: int = 256) -> Path:
    """Write a map as one USD stage (.usda, .usdc or .usdz), atomically.

    Args:
        frames: half-open frame range [A, B) for time samples (default: the whole drive).
        half: store splat attributes as half floats (the *h variants).
        points: add a coloured UsdGeom.Points preview.
        evaluators: deformation evaluators for deformable/smpl nodes (see map_store).
        sky_height: rows of the lat-long sky texture (width 2x).
    Returns `out`.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, Vt

    from gsmap.geometry import rotmat_to_quat
    from gsmap.io.cubemap import cubemap_to_latlong
    from gsmap.io.map_store import compose_params, frame_range, load_map, node_params_at, node_pose_at, summarize_map

    out = Path(out)
    ext = out.suffix.lower()
    if ext not in (".usda", ".usdc", ".usdz", ".usd"):
        raise InputError(f"unknown USD extension {out.suffix!r}; use .usda, .usdc or .usdz", out)
    if out.is_dir():
        raise InputError("output is a folder; give a file name ending in .usda, .usdc or .usdz", out)
    m = load_map(map_dir)
    first, last = _parse_frames(frames, frame_range(m.manifest, m.nodes))
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=f".{out.stem}.", dir=out.parent))
    except OSError as e:
        raise InputError(f"cannot write next to the output ({e.strerror or e})", out) from None
    try:
        layer_name = out.stem + (".usdc" if ext == ".usdz" else ext)
        stage_path = work / layer_name
        stage = Usd.Stage.CreateNew(str(stage_path))
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        stage.SetTimeCodesPerSecond(FPS)
        stage.SetFramesPerSecond(FPS)
        stage.SetStartTimeCode(first)
        stage.SetEndTimeCode(last)

        root = UsdGeom.Xform.Define(stage, "/Map")
        stage.SetDefaultPrim(root.GetPrim())
        root.AddTransformOp().Set(_gf_matrix(FLIP))
        from pxr import Kind

        Usd.ModelAPI(root.GetPrim()).SetKind(Kind.Tokens.assembly)

        bg = next((n for n in m.gaussian_nodes() if n.type == "background"), None)
        if bg is not None:
            p = node_params_at(bg, None)
            _define_splat(stage, "/Map/Background", _splat_arrays(p, half), half)
            if points:
                _define_points(stage, "/Map/Points/Background", p)

        for n in m.gaussian_nodes():
            if n.type == "rigid":
                _export_rigid(stage, n, first, last, half, points, node_pose_at, rotmat_to_quat)
            elif n.type in ("deformable", "smpl"):
                _export_dynamic(stage, n, first, last, half, points, evaluators, node_params_at)

        anchors = _read_anchors(m.root)
        for a in anchors:
            cam = UsdGeom.Camera.Define(stage, f"/Map/Anchors/{_prim_name(a['name'])}")
            cam.AddTransformOp().Set(_gf_matrix(a["T_world_cam"] @ CV_TO_USD_CAM))
            for k, v in camera_from_K(a["K"], a["width"], a["height"]).items():
                cam.GetPrim().GetAttribute(k).Set(float(v))
            cam.CreateProjectionAttr().Set(UsdGeom.Tokens.perspective)
            cam.CreateClippingRangeAttr().Set(Gf.Vec2f(0.1, 1000.0))
            cam.GetPrim().SetCustomDataByKey("gsmap:size", Gf.Vec2i(a["width"], a["height"]))

        centres = None
        if m.manifest.get("trajectory"):
            centres = np.asarray(m.manifest["trajectory"], dtype=np.float64)[:, :3, 3]
        elif anchors:
            centres = np.stack([a["T_world_cam"][:3, 3] for a in sorted(anchors, key=lambda a: a["name"])])
        if centres is not None and len(centres) >= 2:
            c = UsdGeom.BasisCurves.Define(stage, "/Map/Trajectory")
            c.CreateTypeAttr().Set(UsdGeom.Tokens.linear)
            c.CreateCurveVertexCountsAttr().Set(Vt.IntArray([len(centres)]))
            c.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(centres.astype(np.float32)))
            c.CreateWidthsAttr().Set(Vt.FloatArray([0.1]))
            c.SetWidthsInterpolation(UsdGeom.Tokens.constant)
            c.CreateDisplayColorAttr().Set(Vt.Vec3fArray([Gf.Vec3f(1.0, 0.2, 0.1)]))

        sky = m.sky
        extra_files = []
        if sky is not None:
            img = cubemap_to_latlong(sky.tensors["cubemap"].numpy(), sky_height, R_world_dome=FLIP[:3, :3])
            tex_name = f"{out.stem}.sky.exr"
            _write_latlong_exr(work / tex_name, img)
            extra_files.append(tex_name)
            dome = UsdLux.DomeLight.Define(stage, "/Sky")
            dome.CreateTextureFileAttr().Set(Sdf.AssetPath(f"./{tex_name}"))
            dome.CreateTextureFormatAttr().Set(UsdLux.Tokens.latlong)

        summary = summarize_map(m.root)
        stage.GetRootLayer().customLayerData = {
            "gsmap": {
                "gsmap_version": str(summary["gsmap_version"]),
                "schema_version": int(summary["schema_version"]),
                "source_path": str(summary["source"]["path"]),
                "source_layout": str(summary["source"]["layout"]),
                "frames_used": int(summary["frames"]["used"]),
                "gaussians_total": int(summary["gaussians"]["total"]),
                "node_counts": {k: int(v) for k, v in summary["node_counts"].items()},
                "summary_json": json.dumps(summary, allow_nan=True),
            }
        }
        stage.GetRootLayer().Save()
        del stage

        if ext == ".usdz":
            from pxr import UsdUtils

            pkg = work / f"{out.stem}.usdz"
            if not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(stage_path)), str(pkg)):
                raise RuntimeError("usdz packaging failed")
            _replace(pkg, out)
        else:
            for f in extra_files:  # the texture first: a stage never names a missing file
                _replace(work / f, out.parent / f)
            _replace(stage_path, out)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out


def _replace(src: Path, dst: Path) -> None:
    import os

    with open(src, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(src, dst)


def _export_rigid(stage, n, first, last, half, points, node_pose_at, rotmat_to_quat) -> None:
    from pxr import Gf, UsdGeom

    label = str(n.meta.get("label", "object"))
    iid = n.meta.get("instance_id")
    name = _prim_name(f"{label}_{iid}" if iid is not None else n.name)
    x = UsdGeom.Xform.Define(stage, f"/Map/Rigid/{name}")
    x.GetPrim().SetCustomDataByKey("gsmap:node", n.name)
    t_op = x.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
    r_op = x.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)
    vis = x.CreateVisibilityAttr()
    fi = n.tensors["frame_indices"].numpy()
    T_all = n.tensors["T_world_obj"].numpy()
    for f in range(first, last + 1):
        hit = np.nonzero(fi == f)[0]
        T = T_all[hit[0]] if len(hit) else node_pose_at(n, f)
        shown = node_pose_at(n, f) is not None
        if T is not None:
            q = rotmat_to_quat(T[:3, :3])
            t_op.Set(Gf.Vec3d(*T[:3, 3].tolist()), f)
            r_op.Set(Gf.Quatd(float(q[0]), Gf.Vec3d(*q[1:].tolist())), f)
        vis.Set(UsdGeom.Tokens.inherited if shown else UsdGeom.Tokens.invisible, f)
    p = {k: n.tensors[k] for k in ("means", "quats", "log_scales", "opacity_logits", "sh")}
    _define_splat(stage, f"/Map/Rigid/{name}/Gaussians", _splat_arrays(p, half), half)
    if points:
        _define_points(stage, f"/Map/Rigid/{name}/Points", p)


def _export_dynamic(stage, n, first, last, half, points, evaluators, node_params_at) -> None:
    """Deformable/SMPL: world-space positions/orientations (and SH) sampled at every frame."""
    from pxr import UsdGeom, Vt

    path = f"/Map/Dynamic/{_prim_name(n.name)}"
    canon = {k: n.tensors[k] for k in ("means", "quats", "log_scales", "opacity_logits", "sh")}
    sp = _define_splat(stage, path, _splat_arrays(canon, half), half)
    sp.GetPrim().SetCustomDataByKey("gsmap:node", n.name)
    from gsmap.io.map_store import default_evaluator

    has_ev = bool((evaluators or {}).get(n.type) or default_evaluator(n.type))
    sp.GetPrim().SetCustomDataByKey("gsmap:deformation", "evaluator" if has_ev else "box pose only (no evaluator)")
    pos_attr = sp.GetPositionshAttr() if half else sp.GetPositionsAttr()
    rot_attr = sp.GetOrientationshAttr() if half else sp.GetOrientationsAttr()
    sh_attr = sp.GetRadianceSphericalHarmonicsCoefficientshAttr() if half else sp.GetRadianceSphericalHarmonicsCoefficientsAttr()
    vec, quat = (Vt.Vec3hArray, Vt.QuathArray) if half else (Vt.Vec3fArray, Vt.QuatfArray)
    vis = sp.CreateVisibilityAttr()
    for f in range(first, last + 1):
        p = node_params_at(n, f, evaluators)
        if p is not None:
            a = _splat_arrays(p, half)
            pos_attr.Set(vec.FromNumpy(a["positions"]), f)
            rot_attr.Set(quat.FromNumpy(a["orientations"]), f)
            if a["deg"] > 0:
                sh_attr.Set(vec.FromNumpy(a["sh"]), f)
        vis.Set(UsdGeom.Tokens.inherited if p is not None else UsdGeom.Tokens.invisible, f)


def read_splat(prim, time=None) -> dict[str, np.ndarray]:
    """A splat prim's arrays back as numpy (quats reordered to w,x,y,z); float or half."""
    from pxr import Usd, UsdVol

    sp = UsdVol.ParticleField3DGaussianSplat(prim)
    tc = Usd.TimeCode(time) if time is not None else Usd.TimeCode.Default()

    def get(fa, ha):
        v = fa.Get(tc) if fa.HasAuthoredValue() else ha.Get(tc)
        return np.asarray(v) if v is not None else None

    q = get(sp.GetOrientationsAttr(), sp.GetOrientationshAttr())
    sh = get(sp.GetRadianceSphericalHarmonicsCoefficientsAttr(), sp.GetRadianceSphericalHarmonicsCoefficientshAttr())
    deg = sp.GetRadianceSphericalHarmonicsDegreeAttr().Get()
    pos = get(sp.GetPositionsAttr(), sp.GetPositionshAttr())
    return {
        "positions": pos,
        "orientations": q[:, [3, 0, 1, 2]],
        "scales": get(sp.GetScalesAttr(), sp.GetScaleshAttr()),
        "opacities": get(sp.GetOpacitiesAttr(), sp.GetOpacitieshAttr()),
        "sh": sh.reshape(len(pos), (deg + 1) ** 2, 3),
    }
