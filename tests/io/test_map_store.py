"""Map store: round trip, composition, and refusal of corrupted or hostile maps."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from gsmap.errors import InputError
from gsmap.io.atomic import sha256_file
from gsmap.io.map_store import (NodeData, load_gaussians, load_map, node_pose_at, read_manifest, register_evaluator,
                                save_map, summarize_map)
from gsmap.io.sh import sh_basis

from mapfixtures import gaussian_tensors, make_map, run_cli


def _edit_manifest(root: Path, fn) -> None:
    m = json.loads((root / "map.json").read_text())
    fn(m)
    (root / "map.json").write_text(json.dumps(m))


def _refused(root: Path, *words: str) -> str:
    with pytest.raises(InputError) as ei:
        load_map(root)
    line = ei.value.line()
    assert "\n" not in line
    for w in words:
        assert w in line, f"{w!r} not in {line!r}"
    return line


def test_round_trip_tensors_meta_manifest(tiny_map):
    m = load_map(tiny_map)
    assert set(m.nodes) == {"background", "rigid_car_3", "deformable_pedestrian_7", "sky"}
    bg = m.nodes["background"]
    ref = gaussian_tensors(200, 3, 0)
    for k, v in ref.items():
        assert torch.equal(bg.tensors[k], v)
    car = m.nodes["rigid_car_3"]
    assert car.meta == {"instance_id": 3, "label": "Car", "size": [4.0, 1.8, 1.5]}
    assert car.tensors["T_world_obj"].dtype == torch.float64
    assert m.nodes["deformable_pedestrian_7"].meta["mlp"] == {"layers": [11, 16, 7]}
    assert [n.name for n in m.gaussian_nodes()][0] == "background"
    assert m.sky is not None and m.sky.tensors["cubemap"].shape == (6, 8, 8, 3)
    man = m.manifest
    assert man["schema_version"] == 1 and man["init"] == "lidar"
    entry = next(e for e in man["nodes"] if e["name"] == "sky")
    assert entry["file"] == "sky.safetensors" and (tiny_map / "sky.safetensors").is_file()
    entry = next(e for e in man["nodes"] if e["name"] == "rigid_car_3")
    assert entry["file"] == "nodes/rigid_car_3.safetensors" and entry["num_gaussians"] == 50
    assert entry["sha256"] == sha256_file(tiny_map / entry["file"])


def test_summary_counts_and_anchors(tiny_map):
    s = summarize_map(tiny_map)
    assert s["gaussians"]["total"] == 270 and s["node_counts"]["rigid"] == 1
    assert s["anchors"]["count"] == 3 and s["anchors"]["extractors"] == ["xfeat"] and s["anchors"]["index"] == ["netvlad"]
    assert s["metrics"] == {"psnr": 27.5} and s["frames"]["used"] == 9


def test_resave_removes_stale_nodes(tiny_map):
    m = load_map(tiny_map)
    keep = [m.nodes["background"]]
    save_map(tiny_map, {k: v for k, v in m.manifest.items() if k != "nodes"}, keep)
    assert not (tiny_map / "nodes" / "rigid_car_3.safetensors").exists()
    assert set(load_map(tiny_map).nodes) == {"background"}


def test_save_refuses_bad_nodes_and_leaves_folder_untouched(tmp_path):
    bad = gaussian_tensors(10, 1, 0)
    bad["quats"] = bad["quats"][:, :3]
    with pytest.raises(ValueError, match="quats"):
        save_map(tmp_path / "m", {}, [NodeData("background", "background", bad)])
    with pytest.raises(ValueError, match="safe file name"):
        save_map(tmp_path / "m", {}, [NodeData("../x", "background", gaussian_tensors(3, 0, 0))])
    with pytest.raises(InputError, match="schema"):  # manifest lacks source, camera, ...
        save_map(tmp_path / "m", {}, [NodeData("background", "background", gaussian_tensors(3, 0, 0))])
    assert not (tmp_path / "m").exists() or not any((tmp_path / "m").rglob("*"))


# ------------------------------------------------------------------ hostile maps

def test_missing_and_invalid_manifest(tmp_path, tiny_map):
    _refused(tmp_path, "map.json is missing")
    (tiny_map / "map.json").write_text("{not json")
    _refused(tiny_map, "map.json", "not valid JSON")


def test_schema_violation_names_json_path(tiny_map):
    _edit_manifest(tiny_map, lambda m: m["nodes"][1].__setitem__("num_gaussians", "fifty"))
    _refused(tiny_map, "map.json", "$.nodes[1].num_gaussians")


def test_future_schema_version(tiny_map):
    _edit_manifest(tiny_map, lambda m: m.__setitem__("schema_version", 99))
    _refused(tiny_map, "map.json", "schema_version 99 is newer")


def test_truncated_safetensors(tiny_map):
    f = tiny_map / "nodes" / "background.safetensors"
    f.write_bytes(f.read_bytes()[:-100])
    _refused(tiny_map, "background.safetensors", "sha256")  # the hash catches it first
    _edit_manifest(tiny_map, lambda m: m["nodes"][0].__setitem__("sha256", sha256_file(f)))
    _refused(tiny_map, "background.safetensors", "truncated")


def test_sha_mismatch(tiny_map):
    f = tiny_map / "nodes" / "rigid_car_3.safetensors"
    b = bytearray(f.read_bytes())
    b[-5] ^= 0xFF
    f.write_bytes(bytes(b))
    _refused(tiny_map, "rigid_car_3.safetensors", "sha256", "does not match")
    assert load_map(tiny_map, verify=False).nodes["rigid_car_3"].num_gaussians == 50


@pytest.mark.parametrize("bad", ["../outside.safetensors", "nodes/../../outside.safetensors"])
def test_dotdot_path_refused_even_if_target_is_valid(tiny_map, bad):
    outside = tiny_map.parent / "outside.safetensors"
    save_file(gaussian_tensors(200, 3, 0), str(outside))
    _edit_manifest(tiny_map, lambda m: m["nodes"][0].update(file=bad, sha256=sha256_file(outside)))
    _refused(tiny_map, "map.json", "'..'")


def test_absolute_path_refused(tiny_map):
    target = (tiny_map / "nodes" / "background.safetensors").resolve()
    _edit_manifest(tiny_map, lambda m: m["nodes"][0].update(file=str(target)))
    _refused(tiny_map, "map.json", "absolute path")


def test_symlink_out_of_folder_refused(tiny_map):
    outside = tiny_map.parent / "elsewhere.safetensors"
    f = tiny_map / "nodes" / "background.safetensors"
    outside.write_bytes(f.read_bytes())
    f.unlink()
    os.symlink(outside, f)
    _refused(tiny_map, "points outside the folder")
    # a symlinked nodes/ directory is caught the same way
    nodes = tiny_map / "nodes"
    other = tiny_map.parent / "other_nodes"
    nodes.rename(other)
    (other / "background.safetensors").unlink()
    (other / "background.safetensors").write_bytes(outside.read_bytes())
    os.symlink(other, nodes)
    _refused(tiny_map, "points outside the folder")


def _rewrite_node(root: Path, name: str, tensors: dict) -> None:
    f = root / "nodes" / f"{name}.safetensors"
    save_file(tensors, str(f))
    _edit_manifest(root, lambda m: next(e for e in m["nodes"] if e["name"] == name).update(sha256=sha256_file(f)))


@pytest.mark.parametrize("change,words", [
    (lambda t: t.__setitem__("means", t["means"][:, :2].contiguous()), ["'means'", "shape"]),
    (lambda t: t.__setitem__("sh", torch.zeros(len(t["means"]), 5, 3)), ["K=5"]),
    (lambda t: t.__setitem__("opacity_logits", t["opacity_logits"][:-1].contiguous()), ["'opacity_logits'", "disagrees"]),
    (lambda t: t.__setitem__("log_scales", t["log_scales"].double()), ["'log_scales'", "dtype float64"]),
    (lambda t: t.pop("quats"), ["missing tensor 'quats'"]),
    (lambda t: t["means"].__setitem__((0, 0), float("nan")), ["NaN"]),
])
def test_wrong_tensors_refused(tiny_map, change, words):
    t = gaussian_tensors(200, 3, 0)
    change(t)
    _rewrite_node(tiny_map, "background", t)
    _refused(tiny_map, "background.safetensors", *words)


def test_wrong_pose_dtype_in_rigid_node(tiny_map):
    t = dict(load_map(tiny_map).nodes["rigid_car_3"].tensors)
    t["T_world_obj"] = t["T_world_obj"].float()
    _rewrite_node(tiny_map, "rigid_car_3", t)
    _refused(tiny_map, "'T_world_obj'", "float32")


def test_count_mismatch_refused(tiny_map):
    _edit_manifest(tiny_map, lambda m: m["nodes"][0].__setitem__("num_gaussians", 7))
    _refused(tiny_map, "holds 200 Gaussians, map.json says 7")


def test_cli_refuses_hostile_map_with_one_line(tiny_map, tmp_path, capsys):
    _edit_manifest(tiny_map, lambda m: m["nodes"][0].update(file="../../etc/passwd"))
    rc, err = run_cli(["export", "ply", tiny_map, tmp_path / "o.ply"], capsys)
    assert rc == 2, err
    assert err.count("\n") == 1 and "'..'" in err and "map.json" in err
    assert not (tmp_path / "o.ply").exists()


# ------------------------------------------------------------------ composition

def test_load_gaussians_static_and_dynamic(tiny_map):
    m = load_map(tiny_map)
    g = load_gaussians(m)
    assert g["means"].shape == (200, 3) and torch.allclose(g["quats"].norm(dim=1), torch.ones(200))
    bg = m.nodes["background"].tensors
    assert torch.equal(g["scales"], bg["log_scales"].exp())
    assert torch.equal(g["opacities"], torch.sigmoid(bg["opacity_logits"]))
    car = m.nodes["rigid_car_3"]
    T = car.tensors["T_world_obj"][1].numpy()  # frame 3
    d = load_gaussians(m, frame=3, static=False)
    assert d["means"].shape[0] == 200 + 50 + 20  # pedestrian frames 0..4, visible at 3
    expect = car.tensors["means"].double() @ torch.from_numpy(T[:3, :3]).T + torch.from_numpy(T[:3, 3])
    assert torch.allclose(d["means"][200:250].double(), expect, atol=1e-5)
    # frame 5 is hidden for the car (visible[3] == 0), frame 9 outside its track
    assert load_gaussians(m, frame=5, static=False)["means"].shape[0] == 200
    assert load_gaussians(m, frame=9, static=False)["means"].shape[0] == 200


def test_rotated_sh_keeps_colour_seen_from_the_object(tiny_map):
    m = load_map(tiny_map)
    car = m.nodes["rigid_car_3"]
    T = car.tensors["T_world_obj"][0].numpy()  # frame 2
    d = load_gaussians(m, frame=2, static=False)
    sh_w = d["sh"][200:250].double().numpy()
    sh_o = car.tensors["sh"].double().numpy()
    rng = np.random.default_rng(1)
    dirs_o = rng.normal(size=(50, 3))
    dirs_o /= np.linalg.norm(dirs_o, axis=1, keepdims=True)
    dirs_w = dirs_o @ T[:3, :3].T
    c_o = np.einsum("nk,nkc->nc", sh_basis(dirs_o, 3), sh_o)
    c_w = np.einsum("nk,nkc->nc", sh_basis(dirs_w, 3), sh_w)
    assert np.allclose(c_o, c_w, atol=1e-5)


def test_pose_interpolation_between_frames(tmp_path):
    from gsmap.geometry import interpolate_T

    t = gaussian_tensors(5, 0, 0)
    T = np.stack([np.eye(4), np.eye(4)])
    T[1, :3, 3] = [2.0, 0, 0]
    t.update(frame_indices=torch.tensor([0, 4]), T_world_obj=torch.from_numpy(T), visible=torch.ones(2, dtype=torch.uint8))
    node = NodeData("rigid_car_1", "rigid", t, {})
    assert np.allclose(node_pose_at(node, 1), interpolate_T(T[0], T[1], 0.25))
    assert node_pose_at(node, 5) is None


def test_deformation_evaluator_plugs_in(tiny_map):
    m = load_map(tiny_map)
    calls = []

    def ev(node, frame):
        calls.append((node.name, frame))
        n = node.tensors["means"].shape[0]
        return {"means": torch.full((n, 3), float(frame)), "quats": torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1)}

    d = load_gaussians(m, frame=4, static=False, evaluators={"deformable": ev})
    assert calls == [("deformable_pedestrian_7", 4)]
    assert torch.equal(d["means"][-20:], torch.full((20, 3), 4.0))
    with pytest.raises(ValueError):
        register_evaluator("rigid", ev)


# ------------------------------------------------------------------ fuzzing: only InputError, never a crash

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_JSON = st.recursive(st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=False) | st.text(max_size=300),
                     lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4), max_leaves=8)


def _paths(d):
    if isinstance(d, dict):
        yield ()
        for k, v in d.items():
            for p in _paths(v):
                yield (k,) + p
    elif isinstance(d, list):
        yield ()
        for i, v in enumerate(d):
            for p in _paths(v):
                yield (i,) + p
    else:
        yield ()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_manifest_values_give_input_error(tmp_path_factory, data):
    import shutil

    base = tmp_path_factory.getbasetemp() / "fuzz_base"
    if not base.exists():
        make_map(base, n_bg=20, deformable=False, anchors=False)
    root = tmp_path_factory.mktemp("fz")
    shutil.rmtree(root)
    shutil.copytree(base, root, symlinks=True)
    man = json.loads((root / "map.json").read_text())
    paths = [p for p in _paths(man) if p]
    path = data.draw(st.sampled_from(paths))
    action = data.draw(st.sampled_from(["replace", "delete"]))
    parent = man
    for k in path[:-1]:
        parent = parent[k]
    if action == "delete":
        del parent[path[-1]]
    else:
        parent[path[-1]] = data.draw(_JSON)
    (root / "map.json").write_text(json.dumps(man))
    try:
        load_map(root)
    except InputError as e:
        assert "\n" not in e.line()


@settings(max_examples=40, deadline=None)
@given(cut=st.integers(0, 2000), flip=st.integers(0, 2000))
def test_fuzzed_node_bytes_give_input_error(tmp_path_factory, cut, flip):
    import shutil

    base = tmp_path_factory.getbasetemp() / "fuzz_base2"
    if not base.exists():
        make_map(base, n_bg=20, rigid=False, deformable=False, sky=False, anchors=False)
    root = tmp_path_factory.mktemp("fzb")
    shutil.rmtree(root)
    shutil.copytree(base, root)
    f = root / "nodes" / "background.safetensors"
    b = bytearray(f.read_bytes())
    b[flip % len(b)] ^= 0x5A
    b = b[: max(0, len(b) - cut)]
    f.write_bytes(bytes(b))
    _edit_manifest(root, lambda m: m["nodes"][0].__setitem__("sha256", sha256_file(f)))
    try:
        load_map(root)
    except InputError as e:
        assert "background.safetensors" in e.line()


def test_evaluator_errors_become_input_errors(tiny_map):
    m = load_map(tiny_map)

    def broken(node, frame):
        raise KeyError("pos_freqs")

    with pytest.raises(InputError, match="deformable_pedestrian_7.*cannot be deformed"):
        load_gaussians(m, frame=2, static=False, evaluators={"deformable": broken})
    # None: box pose only, even when an evaluator is registered
    register_evaluator("deformable", broken)
    assert load_gaussians(m, frame=3, static=False, evaluators={"deformable": None})["means"].shape[0] == 270


def test_evaluator_without_sh_gets_box_rotated_sh(tiny_map):
    m = load_map(tiny_map)
    node = m.nodes["deformable_pedestrian_7"]

    def ev(nd, frame):
        n = nd.tensors["means"].shape[0]
        return {"means": torch.zeros(n, 3), "quats": torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1)}

    a = load_gaussians(m, frame=1, static=False, evaluators={"deformable": ev})["sh"][-20:, :4]
    b = load_gaussians(m, frame=1, static=False, evaluators={"deformable": None})["sh"][-20:, :4]
    assert torch.allclose(a, b, atol=1e-6) and not torch.allclose(a, node.tensors["sh"], atol=1e-3)


def test_nan_constant_in_manifest_refused(tiny_map):
    text = (tiny_map / "map.json").read_text().replace('"psnr": 27.5', '"psnr": NaN')
    (tiny_map / "map.json").write_text(text)
    _refused(tiny_map, "map.json", "NaN is not allowed")


def test_anchors_symlink_out_of_folder_refused(tiny_map):
    outside = tiny_map.parent / "anchors_elsewhere.json"
    (tiny_map / "anchors" / "anchors.json").rename(outside)
    os.symlink(outside, tiny_map / "anchors" / "anchors.json")
    with pytest.raises(InputError, match="points outside the folder"):
        summarize_map(tiny_map)


def test_unwritable_output_is_an_input_error(tiny_map, tmp_path, capsys, monkeypatch):
    import tempfile

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied")

    rc, err = run_cli(["export", "ply", tiny_map, tmp_path], capsys)
    assert rc == 2 and "is a directory" in err
    monkeypatch.setattr(tempfile, "mkstemp", denied)  # a read-only output folder, simulated (tests may run as root)
    monkeypatch.setattr(tempfile, "mkdtemp", denied)
    rc, err = run_cli(["export", "ply", tiny_map, tmp_path / "x.ply"], capsys)
    assert rc == 2 and "cannot write the PLY (Permission denied)" in err
    rc, err = run_cli(["export", "usd", tiny_map, tmp_path / "x.usdc"], capsys)
    assert rc == 2 and "cannot write" in err and "Permission denied" in err
    assert not list(tmp_path.glob("x.*"))
