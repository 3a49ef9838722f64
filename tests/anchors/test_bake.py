"""bake_anchors on a tiny map: files, manifest, round trips, library API, resume,
incremental extractors, corrupted and mismatched files refused."""
import json
import shutil

import numpy as np
import pytest

from gsmap.anchors import bake as bake_mod
from gsmap.anchors.bake import bake_anchors
from gsmap.anchors.config import AnchorConfig
from gsmap.anchors.store import AnchorLibrary, read_manifest
from gsmap.errors import InputError
from gsmap.io.schema import validate

from anchor_fixtures import H, K, W, make_map

# SIFT only (the default also bakes XFeat, covered by tests/reloc/test_locate_e2e.py)
CFG = AnchorConfig(spacing=4.0, max_yaw=15.0, lateral=(-1.0, 0.0, 1.0), yaw=(0.0, 10.0), backend="cpu",
                   vlad_k=8, max_keypoints=512, features=("sift+nn",))


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    m = make_map(tmp_path_factory.mktemp("bake") / "MAP")
    bake_anchors(m, CFG)
    return m


def _copy(src, tmp_path):
    dst = tmp_path / "MAP"
    shutil.copytree(src, dst)
    return dst


def test_layout_and_manifest(baked):
    out = baked / "anchors"
    m = json.loads((out / "anchors.json").read_text())
    validate(m, "anchors")
    names = [a["name"] for a in m["anchors"]]
    assert len(names) == 4 * 3 * 2  # keyframes 0, 4, 8, 11 x lateral x yaw
    assert "f000004_l-1_y+10" in names
    for n in names:
        for rel in (f"rgb/{n}.png", f"depth/{n}.exr", f"alpha/{n}.png"):
            assert (out / rel).is_file()
    assert (out / "features" / "sift.h5").is_file()
    assert set(m["index"]) == {"vlad-sift"} and m["default_descriptor"] == "vlad-sift"
    assert (out / "index" / "vlad-sift.safetensors").is_file() and (out / "index" / "vlad-sift.faiss").is_file()
    assert json.loads((out / "config.json").read_text())["spacing"] == 4.0
    assert not (out / ".staging").exists() and not (out / ".lock").exists()
    assert not list(out.rglob(".*.tmp*"))


def test_library_round_trips(baked):
    lib = AnchorLibrary.load(baked)
    assert len(lib) == 24 and lib.extractors == ["sift"]
    a = lib.anchors[lib.index_of("f000004_l+1_y+0")]
    assert a.source_frame == 4 and a.offset == {"lateral_m": 1.0, "yaw_deg": 0.0}
    assert np.allclose(a.T_world_cam[:3, 3], [1.0, 0.0, 4.0]) and np.allclose(a.K, K)
    assert (a.width, a.height) == (W, H)
    rgb, depth, alpha = lib.rgb(a.name), lib.depth(a.name), lib.alpha(a.name)
    assert rgb.shape == (H, W, 3) and depth.shape == (H, W) and alpha.shape == (H, W)
    # the stored files equal a fresh render (PNG quantisation aside)
    from gsmap.anchors.render import render_static_rgbd
    from gsmap.geometry import invert_T
    from gsmap.io.map_store import load_map

    r_rgb, r_depth, r_alpha = render_static_rgbd(load_map(baked), K, invert_T(a.T_world_cam), W, H, backend="cpu")
    assert np.abs(rgb - r_rgb).max() <= 0.5 / 255 + 1e-6
    assert np.array_equal(np.isinf(depth), np.isinf(r_depth))
    assert np.allclose(depth[np.isfinite(depth)], r_depth[np.isfinite(r_depth)])
    assert np.abs(alpha - r_alpha).max() <= 0.5 / 255 + 1e-6
    assert np.isinf(depth).any() and np.isfinite(depth).mean() > 0.5
    f = lib.features("sift", a.name)
    assert len(f) > 10 and f.descriptors.shape[1] == 128 and f.image_size == (W, H)
    # features were extracted from exactly the stored PNG
    from gsmap.features import get_pipeline

    ex, _ = get_pipeline("sift+nn", max_keypoints=CFG.max_keypoints)
    again = ex.extract(rgb)
    assert np.allclose(again.keypoints, f.keypoints) and np.allclose(again.descriptors, f.descriptors)


def test_retrieval_finds_the_anchor_itself_and_respects_the_prior(baked):
    lib = AnchorLibrary.load(baked)
    for i in (0, 7, 13, 23):
        name = lib.anchors[i].name
        g = lib.global_descriptor(lib.features("sift", name))
        assert np.linalg.norm(g) == pytest.approx(1.0, abs=1e-4)
        top = lib.retrieve(g, 5)
        assert top[0][0] == i and top[0][1] == pytest.approx(1.0, abs=1e-4)
        assert [s for _, s in top] == sorted([s for _, s in top], reverse=True)
    g = lib.global_descriptor(lib.features("sift", lib.anchors[0].name))
    prior = np.array([0.0, 0.0, 8.0])
    top = lib.retrieve(g, 5, prior_xyz=prior, radius=1.5)
    assert top and all(np.linalg.norm(lib.anchors[i].centre - prior) <= 1.5 for i, _ in top)
    assert lib.retrieve(g, 5, prior_xyz=[500.0, 0, 0], radius=2.0) == []
    with pytest.raises(InputError, match="radius"):
        lib.retrieve(g, 5, prior_xyz=prior, radius=None)


def test_rerun_skips_everything(baked, tmp_path, monkeypatch):
    m = _copy(baked, tmp_path)
    before = {p: p.stat().st_mtime_ns for p in (m / "anchors").rglob("*") if p.is_file()}
    monkeypatch.setattr("gsmap.anchors.render.render_static_rgbd",
                        lambda *a, **k: pytest.fail("re-run must not render"))
    bake_anchors(m, CFG)
    after = {p: p.stat().st_mtime_ns for p in (m / "anchors").rglob("*") if p.is_file()}
    changed = {p.name for p in before if after.get(p) != before[p]}
    assert changed <= {"anchors.json", "config.json", ".progress.json"}
    AnchorLibrary.load(m).verify_all()


def test_killed_bake_resumes(baked, tmp_path, monkeypatch):
    m = _copy(baked, tmp_path)
    out = m / "anchors"
    shutil.rmtree(out)
    import gsmap.anchors.render as render_mod

    real = render_mod.render_static_rgbd
    calls = {"n": 0}

    def dying(*a, **k):
        calls["n"] += 1
        if calls["n"] == 10:
            raise KeyboardInterrupt  # killed half-way
        return real(*a, **k)

    monkeypatch.setattr(render_mod, "render_static_rgbd", dying)
    with pytest.raises(KeyboardInterrupt):
        bake_anchors(m, CFG)
    assert not (out / "anchors.json").exists() and not (out / ".lock").exists()
    assert len(list((out / "rgb").glob("*.png"))) == 9
    assert len(list((out / ".staging" / "sift").glob("*.safetensors"))) == 9
    calls["n"] = -1000
    bake_anchors(m, CFG)
    assert calls["n"] == -1000 + 15  # only the 15 missing anchors rendered
    lib = AnchorLibrary.load(m)
    ref = AnchorLibrary.load(baked)
    assert [a.name for a in lib.anchors] == [a.name for a in ref.anchors]
    lib.verify_all()
    a = lib.anchors[3].name
    assert np.array_equal(lib.features("sift", a).descriptors, ref.features("sift", a).descriptors)


def test_adding_an_extractor_computes_only_its_features(baked, tmp_path, monkeypatch):
    m = _copy(baked, tmp_path)
    sift_h5 = m / "anchors" / "features" / "sift.h5"
    stamp = sift_h5.stat().st_mtime_ns
    monkeypatch.setattr("gsmap.anchors.render.render_static_rgbd",
                        lambda *a, **k: pytest.fail("adding an extractor must not render"))
    bake_anchors(m, CFG.replace(features=("orb+bf",)))
    lib = AnchorLibrary.load(m)
    assert lib.extractors == ["orb", "sift"]
    assert sift_h5.stat().st_mtime_ns == stamp
    assert set(lib.manifest["index"]) == {"vlad-orb", "vlad-sift"}
    assert lib.default_descriptor == "vlad-orb"
    name = lib.anchors[5].name
    g = lib.global_descriptor(lib.features("orb", name))
    assert lib.retrieve(g, 1)[0][0] == 5
    g = lib.global_descriptor(lib.features("sift", name), extractor="sift")
    assert lib.retrieve(g, 1, extractor="sift")[0][0] == 5
    with pytest.raises(InputError, match="codebook"):
        lib.global_descriptor(lib.features("sift", name))  # sift descriptors against the orb index


def test_changed_selection_removes_stale_anchors(baked, tmp_path):
    m = _copy(baked, tmp_path)
    bake_anchors(m, CFG.replace(lateral=(0.0,)))
    lib = AnchorLibrary.load(m)
    assert len(lib) == 8
    assert len(list((m / "anchors" / "rgb").glob("*.png"))) == 8
    lib.verify_all()


def test_corrupted_file_refused_with_one_line(baked, tmp_path):
    m = _copy(baked, tmp_path)
    lib = AnchorLibrary.load(m)
    name = lib.anchors[2].name
    p = m / "anchors" / "depth" / f"{name}.exr"
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))
    with pytest.raises(InputError) as e:
        AnchorLibrary.load(m).depth(name)
    msg = e.value.line()
    assert "sha256 does not match" in msg and f"{name}.exr" in msg and "\n" not in msg
    # the index is checked at load
    ix = m / "anchors" / "index" / "vlad-sift.faiss"
    ix.write_bytes(ix.read_bytes()[:-10])
    with pytest.raises(InputError, match="vlad-sift.faiss: sha256 does not match"):
        AnchorLibrary.load(m)


def test_missing_file_and_bad_manifest_refused(baked, tmp_path):
    m = _copy(baked, tmp_path)
    name = AnchorLibrary.load(m).anchors[0].name
    (m / "anchors" / "rgb" / f"{name}.png").unlink()
    with pytest.raises(InputError, match="missing"):
        AnchorLibrary.load(m).rgb(name)
    mp = m / "anchors" / "anchors.json"
    good = json.loads(mp.read_text())
    for mutate, match in [
        (lambda d: d["anchors"][0].__setitem__("name", "../evil"), "anchors"),
        (lambda d: d["anchors"][0]["files"]["rgb"].__setitem__("path", "../../map.json"), "anchors"),
        (lambda d: d["anchors"][1].__setitem__("name", d["anchors"][0]["name"]), "duplicate anchor name"),
        (lambda d: d.__setitem__("schema_version", 99), "newer than this gsmap supports"),
        (lambda d: d["anchors"][0].pop("T_world_cam"), "T_world_cam"),
    ]:
        d = json.loads(json.dumps(good))
        mutate(d)
        mp.write_text(json.dumps(d))
        with pytest.raises(InputError, match=match):
            read_manifest(m)
    mp.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        AnchorLibrary.load(m)
    mp.unlink()
    with pytest.raises(InputError, match="bake-anchors"):
        AnchorLibrary.load(m)


def test_anchors_from_another_map_refused(baked, tmp_path):
    m = _copy(baked, tmp_path)
    other = make_map(tmp_path / "OTHER", seed=5)
    shutil.copytree(m / "anchors", other / "anchors")
    with pytest.raises(InputError, match="different version of this map"):
        AnchorLibrary.load(other)


def test_concurrent_bake_refused(baked, tmp_path):
    import os
    import socket

    from gsmap.errors import LockedError

    m = _copy(baked, tmp_path)
    (m / "anchors" / ".lock").write_text(json.dumps({"pid": os.getppid(), "host": socket.gethostname()}))
    with pytest.raises(LockedError, match="another bake"):
        bake_anchors(m, CFG)


def test_map_without_trajectory_refused(tmp_path):
    m = make_map(tmp_path / "MAP")
    d = json.loads((m / "map.json").read_text())
    d.pop("trajectory")
    (m / "map.json").write_text(json.dumps(d))
    with pytest.raises(InputError, match="trajectory"):
        bake_anchors(m, CFG)


def test_corrupted_features_file_is_rebuilt_by_a_rerun(baked, tmp_path, monkeypatch):
    m = _copy(baked, tmp_path)
    h5 = m / "anchors" / "features" / "sift.h5"
    h5.write_bytes(h5.read_bytes()[: h5.stat().st_size // 2])
    monkeypatch.setattr("gsmap.anchors.render.render_static_rgbd",
                        lambda *a, **k: pytest.fail("features are re-extracted from the stored renders"))
    bake_anchors(m, CFG)
    lib = AnchorLibrary.load(m)
    lib.verify_all()
    ref = AnchorLibrary.load(baked)
    n = lib.anchors[4].name
    assert np.array_equal(lib.features("sift", n).keypoints, ref.features("sift", n).keypoints)
