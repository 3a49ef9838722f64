"""OpenUSD export: values, time samples, cameras, sky, and a clean stage."""
from __future__ import annotations

import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import torch

pxr = pytest.importorskip("pxr")
from pxr import Gf, Usd, UsdGeom, UsdLux, UsdValidation  # noqa: E402

from gsmap.errors import InputError  # noqa: E402
from gsmap.io.cubemap import sample_cubemap  # noqa: E402
from gsmap.io.map_store import load_map, node_params_at  # noqa: E402
from gsmap.io.usd import FLIP, export_usd, read_splat, usd_matrix_to_T  # noqa: E402

from mapfixtures import make_map, run_cli  # noqa: E402


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("usd")
    root = make_map(d / "map")
    from gsmap.io import map_store

    with pytest.MonkeyPatch.context() as mp:  # made-up MLP weights: no gsmap.scene evaluator (see conftest)
        mp.setattr(map_store, "_EVALUATORS", {"__tried_scene__": True})
        out = export_usd(root, d / "map.usdc", points=True)
    return root, out


def _expected(node_tensors):
    return {
        "positions": node_tensors["means"].numpy(),
        "orientations": node_tensors["quats"].numpy(),
        "scales": torch.exp(node_tensors["log_scales"]).numpy(),
        "opacities": torch.sigmoid(node_tensors["opacity_logits"]).numpy(),
        "sh": node_tensors["sh"].numpy(),
    }


def test_background_values_exact_in_float(exported):
    root, out = exported
    stage = Usd.Stage.Open(str(out))
    got = read_splat(stage.GetPrimAtPath("/Map/Background"))
    want = _expected(load_map(root).nodes["background"].tensors)
    for k in want:
        assert got[k].dtype == np.float32 and np.array_equal(got[k], want[k]), k
    car = read_splat(stage.GetPrimAtPath("/Map/Rigid/Car_3/Gaussians"))
    assert np.array_equal(car["positions"], load_map(root).nodes["rigid_car_3"].tensors["means"].numpy())
    assert UsdGeom.Points(stage.GetPrimAtPath("/Map/Points/Background")).GetPointsAttr().Get().__len__() == 200


def test_half_within_half_precision(exported, tmp_path):
    root, _ = exported
    out = export_usd(root, tmp_path / "h.usda", half=True)
    stage = Usd.Stage.Open(str(out))
    prim = stage.GetPrimAtPath("/Map/Background")
    assert not prim.GetAttribute("positions").HasAuthoredValue()
    got = read_splat(prim)
    want = _expected(load_map(root).nodes["background"].tensors)
    for k in want:
        assert got[k].dtype == np.float16, k
        np.testing.assert_allclose(got[k].astype(np.float32), want[k], rtol=2 ** -10, atol=2 ** -14, err_msg=k)


def test_stage_metadata(exported):
    root, out = exported
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0 and UsdGeom.GetStageUpAxis(stage) == "Y"
    assert stage.GetTimeCodesPerSecond() == 10
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, 9)
    meta = stage.GetRootLayer().customLayerData["gsmap"]
    assert meta["gaussians_total"] == 270 and meta["source_path"] == "/data/drive"
    assert json.loads(meta["summary_json"])["node_counts"]["rigid"] == 1
    # the map world (y down, z forward) becomes Y-up: road normal -y_world -> +Y
    M = usd_matrix_to_T(UsdGeom.Xformable(stage.GetPrimAtPath("/Map")).ComputeLocalToWorldTransform(0))
    assert np.allclose(M[:3, :3] @ [0, -1, 0], [0, 1, 0])


def test_rigid_transform_and_visibility_at_each_time_code(exported):
    root, out = exported
    stage = Usd.Stage.Open(str(out))
    node = load_map(root).nodes["rigid_car_3"]
    prim = stage.GetPrimAtPath("/Map/Rigid/Car_3/Gaussians")
    img = UsdGeom.Imageable(prim)
    fi = node.tensors["frame_indices"].tolist()
    for f in range(0, 10):
        if f in fi:
            i = fi.index(f)
            M = usd_matrix_to_T(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(f))
            T = np.linalg.inv(FLIP) @ M
            np.testing.assert_allclose(T, node.tensors["T_world_obj"][i].numpy(), atol=1e-9)
            want = "inherited" if node.tensors["visible"][i] else "invisible"
        else:
            want = "invisible"
        assert img.ComputeVisibility(f) == want, f


def test_deformable_positions_time_sampled(exported):
    root, out = exported
    stage = Usd.Stage.Open(str(out))
    m = load_map(root)
    node = m.nodes["deformable_pedestrian_7"]
    prim = stage.GetPrimAtPath("/Map/Dynamic/deformable_pedestrian_7")
    for f in (0, 1, 3):
        got = read_splat(prim, f)
        want = node_params_at(node, f)
        np.testing.assert_array_equal(got["positions"], want["means"].numpy())
        np.testing.assert_array_equal(got["orientations"], want["quats"].numpy())
    assert UsdGeom.Imageable(prim).ComputeVisibility(7) == "invisible"


def test_anchor_camera_projects_like_gsmap(exported):
    root, out = exported
    stage = Usd.Stage.Open(str(out))
    anchors = json.loads((root / "anchors" / "anchors.json").read_text())["anchors"]
    rng = np.random.default_rng(0)
    for a in anchors:
        T_world_cam = np.array(a["T_world_cam"])
        K = np.array(a["K"])
        W, H = a["width"], a["height"]
        cam = UsdGeom.Camera(stage.GetPrimAtPath(f"/Map/Anchors/{a['name']}")).GetCamera(Usd.TimeCode.Default())
        fr = cam.frustum
        VP = fr.ComputeViewMatrix() * fr.ComputeProjectionMatrix()
        # points in front of the camera spread over the image
        uv = rng.uniform([0, 0], [W - 1, H - 1], size=(20, 2))
        z = rng.uniform(2, 40, size=20)
        p_cam = np.c_[(uv[:, 0] - K[0, 2]) / K[0, 0] * z, (uv[:, 1] - K[1, 2]) / K[1, 1] * z, z]
        p_world = p_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
        for pw in p_world:
            T_cam_world = np.linalg.inv(T_world_cam)
            q = K @ (T_cam_world[:3, :3] @ pw + T_cam_world[:3, 3])
            u_gs, v_gs = q[0] / q[2], q[1] / q[2]
            ps = FLIP[:3, :3] @ pw  # stage coordinates
            ndc = VP.Transform(Gf.Vec3d(*ps.tolist()))
            u = (ndc[0] + 1) / 2 * W - 0.5
            v = (1 - ndc[1]) / 2 * H - 0.5
            assert abs(u - u_gs) < 0.5 and abs(v - v_gs) < 0.5, (u, u_gs, v, v_gs)
            assert abs(u - u_gs) < 1e-3 and abs(v - v_gs) < 1e-3  # in fact exact up to float32 camera attributes


def test_trajectory_curve(exported):
    root, out = exported
    stage = Usd.Stage.Open(str(out))
    pts = np.asarray(UsdGeom.BasisCurves(stage.GetPrimAtPath("/Map/Trajectory")).GetPointsAttr().Get())
    want = np.asarray(load_map(root).manifest["trajectory"])[:, :3, 3]
    assert np.allclose(pts, want)


def test_sky_dome_texture_matches_cube_map(exported):
    import OpenEXR

    root, out = exported
    stage = Usd.Stage.Open(str(out))
    dome = UsdLux.DomeLight(stage.GetPrimAtPath("/Sky"))
    assert dome.GetTextureFormatAttr().Get() == "latlong"
    tex = out.parent / dome.GetTextureFileAttr().Get().path
    with OpenEXR.File(str(tex)) as f:
        img = np.asarray(f.channels()["RGB"].pixels)
    H = img.shape[0]
    assert img.shape == (H, 2 * H, 3)
    # the pixel at latitude 0, longitude 0 looks along the stage's +Z = world -z
    row, col = H // 2, H  # centre texel just below the equator, longitude ~0
    lat = np.pi / 2 - np.pi * (row + 0.5) / H
    lon = np.pi - 2 * np.pi * (col + 0.5) / (2 * H)
    d_stage = np.array([np.cos(lat) * np.sin(lon), np.sin(lat), np.cos(lat) * np.cos(lon)])
    cube = load_map(root).sky.tensors["cubemap"].numpy()
    want = sample_cubemap(cube, (FLIP[:3, :3] @ d_stage)[None])[0]
    np.testing.assert_allclose(img[row, col], want, atol=1e-6)


def test_usdz_packs_the_sky_and_frames_option(exported, tmp_path):
    root, _ = exported
    out = export_usd(root, tmp_path / "m.usdz", frames=(2, 5))
    names = zipfile.ZipFile(out).namelist()
    assert names[0].endswith(".usdc") and any(n.endswith(".exr") for n in names)
    stage = Usd.Stage.Open(str(out))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (2, 4)
    x = UsdGeom.Xformable(stage.GetPrimAtPath("/Map/Rigid/Car_3"))
    assert x.GetOrderedXformOps()[0].GetTimeSamples() == [2.0, 3.0, 4.0]
    with pytest.raises(InputError, match="extension"):
        export_usd(root, tmp_path / "m.obj")


def test_stage_opens_without_errors_or_warnings(exported):
    _, out = exported
    code = ("import sys; from pxr import Usd, UsdGeom\n"
            "s = Usd.Stage.Open(sys.argv[1])\n"
            "for p in s.Traverse():\n"
            "    [a.Get(t) for a in p.GetAttributes() for t in [Usd.TimeCode.Default(), 0, 4]]\n"
            "UsdGeom.BBoxCache(0, ['default']).ComputeWorldBound(s.GetPseudoRoot())\n")
    r = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True, text=True)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    stage = Usd.Stage.Open(str(out))
    errors = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators()).Validate(stage)
    assert [e.GetMessage() for e in errors] == []


def test_cli_export_usd(exported, tmp_path, capsys):
    root, _ = exported
    rc, err = run_cli(["export", "usd", root, tmp_path / "c.usda", "--frames", "0:3", "--half", "--quiet"], capsys)
    assert rc == 0, err
    assert Usd.Stage.Open(str(tmp_path / "c.usda")).GetEndTimeCode() == 2
    rc, err = run_cli(["export", "usd", root, tmp_path / "d.usda", "--frames", "5:2"], capsys)
    assert rc == 2 and "--frames" in err


def test_scene_deformable_node_goes_through_its_evaluator(tmp_path):
    """A deformable node as gsmap.scene stores it is deformed by gsmap.scene's own evaluator."""
    deformable = pytest.importorskip("gsmap.scene.deformable")
    graph = pytest.importorskip("gsmap.scene.graph")
    from gsmap.io.map_store import NodeData, save_map
    from gsmap.scene.gaussians import GaussianSet

    from mapfixtures import gaussian_tensors, track

    root = make_map(tmp_path / "m", deformable=False, anchors=False)
    m = load_map(root)
    tr = track(list(range(0, 6)), 9)
    node = deformable.DeformableNode("deformable_pedestrian_7", GaussianSet.from_tensors(gaussian_tensors(30, 3, 4, 0.5)),
                                     tr["frame_indices"].numpy(), tr["T_world_obj"].numpy(),
                                     tr["visible"].numpy().astype(bool), (0.8, 0.6, 1.8), 7, "Pedestrian")
    meta, tens = node.to_store()
    nd = NodeData(node.name, "deformable", {k: v.detach() for k, v in tens.items()}, meta)
    save_map(root, {k: v for k, v in m.manifest.items() if k != "nodes"}, list(m.nodes.values()) + [nd])
    graph.register_map_evaluators()  # into the registry the autouse fixture isolated
    out = export_usd(root, tmp_path / "d.usda")
    stage = Usd.Stage.Open(str(out))
    prim = stage.GetPrimAtPath("/Map/Dynamic/deformable_pedestrian_7")
    assert prim.GetCustomData()["gsmap"]["deformation"] == "evaluator"
    with torch.no_grad():
        want = node.world(1.0).means.numpy()
    np.testing.assert_allclose(read_splat(prim, 1)["positions"], want, atol=1e-5)
