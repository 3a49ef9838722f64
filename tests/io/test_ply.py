"""Standard 3DGS PLY: exact round trip, layout, refusal of broken files."""
from __future__ import annotations


import numpy as np
import pytest
import torch

from gsmap.errors import InputError
from gsmap.io.map_store import load_map
from gsmap.io.ply import export_ply, import_ply, ply_property_names, read_gaussians_ply, write_gaussians_ply

from mapfixtures import gaussian_tensors, run_cli


def test_round_trip_export_import_export_is_byte_identical(tiny_map, tmp_path):
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    export_ply(tiny_map, a)
    import_ply(a, tmp_path / "imported")
    export_ply(tmp_path / "imported", b)
    assert a.read_bytes() == b.read_bytes()
    m = load_map(tmp_path / "imported")
    assert m.manifest["init"] == "ply" and list(m.nodes) == ["background"]
    for k, v in load_map(tiny_map).nodes["background"].tensors.items():
        assert torch.equal(m.nodes["background"].tensors[k], v), k


def test_layout_is_the_3dgs_one(tmp_path):
    p = gaussian_tensors(7, 2, 3)
    f = write_gaussians_ply(tmp_path / "x.ply", p)
    raw = f.read_bytes()
    head, _, body = raw.partition(b"end_header\n")
    names = [ln.split()[-1].decode() for ln in head.splitlines() if ln.startswith(b"property")]
    assert names == ply_property_names(9) and b"binary_little_endian" in head
    arr = np.frombuffer(body, dtype=[(n, "<f4") for n in names])
    # channel-major rest: f_rest_0..7 are R's 8 rest coefficients, then G, then B
    assert arr["f_rest_0"][2] == p["sh"][2, 1, 0] and arr["f_rest_8"][2] == p["sh"][2, 1, 1]
    assert arr["f_rest_17"][4] == p["sh"][4, 2, 2]
    assert arr["rot_0"][1] == p["quats"][1, 0] and arr["scale_2"][6] == p["log_scales"][6, 2]
    assert arr["opacity"][5] == p["opacity_logits"][5] and np.all(arr["nx"] == 0)
    # open3d's own 3DGS reader agrees with our reading of the layout
    o3d = pytest.importorskip("open3d")
    pc = o3d.t.io.read_point_cloud(str(f))
    assert np.array_equal(pc.point["f_rest"].numpy(), p["sh"][:, 1:].numpy())
    assert np.array_equal(pc.point["rot"].numpy(), p["quats"].numpy())


def test_frame_bakes_dynamic_nodes(tiny_map, tmp_path):
    export_ply(tiny_map, tmp_path / "d.ply", frame=3, static=False)
    assert read_gaussians_ply(tmp_path / "d.ply")["means"].shape[0] == 270


def _strip_property(src, dst, prop: str) -> None:
    p = read_gaussians_ply(src)
    raw = src.read_bytes()
    head, _, body = raw.partition(b"end_header\n")
    names = [ln.split()[-1].decode() for ln in head.splitlines() if ln.startswith(b"property")]
    arr = np.frombuffer(body, dtype=[(n, "<f4") for n in names])
    keep = [n for n in names if n != prop]
    out = np.empty(len(arr), dtype=[(n, "<f4") for n in keep])
    for n in keep:
        out[n] = arr[n]
    h = f"ply\nformat binary_little_endian 1.0\nelement vertex {len(arr)}\n" + "".join(f"property float {n}\n" for n in keep)
    dst.write_bytes((h + "end_header\n").encode() + out.tobytes())
    assert p["means"].shape[0] == len(arr)


def test_missing_property_refused_with_clear_message(tiny_map, tmp_path, capsys):
    export_ply(tiny_map, tmp_path / "a.ply")
    _strip_property(tmp_path / "a.ply", tmp_path / "b.ply", "opacity")
    with pytest.raises(InputError, match="lacks property opacity"):
        read_gaussians_ply(tmp_path / "b.ply")
    rc, err = run_cli(["import", "ply", tmp_path / "b.ply", "-o", tmp_path / "m"], capsys)
    assert rc == 2 and "b.ply" in err and "opacity" in err and err.count("\n") == 1
    assert not (tmp_path / "m").exists()
    _strip_property(tmp_path / "a.ply", tmp_path / "c.ply", "f_rest_44")
    with pytest.raises(InputError, match="f_rest"):
        read_gaussians_ply(tmp_path / "c.ply")


@pytest.mark.parametrize("mangle,words", [
    (lambda b: b[:-10], "truncated"),
    (lambda b: b.replace(b"binary_little_endian", b"ascii"), "not supported"),
    (lambda b: b"PNG" + b, "not a PLY"),
    (lambda b: b.replace(b"end_header\n", b"end_headr\n"), "bad PLY header line"),
    (lambda b: b.replace(b"element vertex 200", b"element vertex -3"), "negative"),
])
def test_broken_plys_refused(tiny_map, tmp_path, mangle, words):
    export_ply(tiny_map, tmp_path / "a.ply")
    (tmp_path / "bad.ply").write_bytes(mangle((tmp_path / "a.ply").read_bytes()))
    with pytest.raises(InputError, match=words):
        read_gaussians_ply(tmp_path / "bad.ply")


def test_import_like_copies_camera_and_trajectory(tiny_map, tmp_path):
    export_ply(tiny_map, tmp_path / "a.ply")
    import_ply(tmp_path / "a.ply", tmp_path / "m", like=tiny_map)
    m = load_map(tmp_path / "m")
    ref = load_map(tiny_map).manifest
    assert m.manifest["camera"] == ref["camera"] and m.manifest["trajectory"] == ref["trajectory"]
