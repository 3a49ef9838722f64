"""`locate` end to end on a small map (a textured corridor of Gaussians): a query
rendered off the mapping path is localized to centimetres, and queries that are
not what they seem fail cleanly or exit 2 (issue 8), never a crash or a wrong pose."""
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest

from gsmap.geometry import invert_T, make_T, pose_error, so3_exp

ROOT = Path(__file__).resolve().parents[2]
SCHEMA = json.loads((ROOT / "schemas" / "locate_result.schema.json").read_text())
_spec = importlib.util.spec_from_file_location("corridor_fixture", ROOT / "tests" / "anchors" / "anchor_fixtures.py")
corridor = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(corridor)


@pytest.fixture(scope="module")
def corridor_map(tmp_path_factory):
    from gsmap.anchors import AnchorConfig, bake_anchors

    map_dir = corridor.make_map(tmp_path_factory.mktemp("loc") / "MAP", n_frames=16)
    bake_anchors(map_dir, AnchorConfig(spacing=2.0, lateral=(-1.0, 0.0, 1.0), yaw=(0.0,)))
    return map_dir


def render_query(map_dir: Path, T_world_cam: np.ndarray) -> np.ndarray:
    from gsmap.anchors.render import render_static_rgbd
    from gsmap.io.map_store import load_map

    rgb, _, _ = render_static_rgbd(load_map(map_dir), corridor.K, invert_T(T_world_cam), corridor.W, corridor.H)
    return rgb


def test_query_off_the_path_is_localized_to_centimetres(corridor_map, tmp_path):
    from gsmap.io.images import write_rgb
    from gsmap.reloc.config import LocateConfig
    from gsmap.reloc.locate import locate

    T_gt = make_T(so3_exp([0.0, np.radians(4.0), 0.0]), [0.45, -0.1, 7.3])
    q = write_rgb(tmp_path / "q.png", render_query(corridor_map, T_gt))
    res = locate(corridor_map, q, LocateConfig(min_inliers=20, min_spread=0.05))
    jsonschema.validate(res, SCHEMA)
    assert res["status"] == "localized", res["reason"]
    dt, dr = pose_error(np.array(res["T_world_cam"]), T_gt)
    assert dt < 0.03 and np.degrees(dr) < 0.3, (dt, np.degrees(dr))
    assert res["iterations"][0]["source"].startswith("anchor:")
    assert set(res["timings_ms"]) >= {"extract", "retrieval", "match", "pnp", "total"}


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "gsmap_cli.main", *map(str, args)], capture_output=True,
                          text=True, timeout=300)


def _weird_queries(folder: Path, good_rgb: np.ndarray) -> dict[str, Path]:
    h, w = good_rgb.shape[:2]
    rng = np.random.default_rng(0)
    u8 = (good_rgb * 255).astype(np.uint8)[:, :, ::-1]
    files = {}

    def put(name, img):
        cv2.imwrite(str(folder / name), img)
        files[name] = folder / name

    put("black.png", np.zeros((h, w, 3), np.uint8))
    put("white.png", np.full((h, w, 3), 255, np.uint8))
    put("noise.png", rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
    put("one_pixel.png", np.zeros((1, 1, 3), np.uint8))
    put("gray.png", cv2.cvtColor(u8, cv2.COLOR_BGR2GRAY))
    put("sixteen_bit.png", u8.astype(np.uint16) * 257)
    put("rgba.png", np.dstack([u8, np.full((h, w), 255, np.uint8)]))
    put("query.jpg", u8)
    good = cv2.imencode(".png", u8)[1].tobytes()
    (folder / "truncated.png").write_bytes(good[: len(good) // 2])
    files["truncated.png"] = folder / "truncated.png"
    (folder / "not_an_image.png").write_text("hello")
    files["not_an_image.png"] = folder / "not_an_image.png"
    return files


def test_queries_that_are_not_what_they_seem(corridor_map, tmp_path):
    T_gt = make_T(np.eye(3), [0.0, 0.0, 6.0])
    good = render_query(corridor_map, T_gt)
    outcomes = {}
    for name, path in _weird_queries(tmp_path, good).items():
        p = _cli("locate", corridor_map, path)
        assert "Traceback" not in p.stderr, (name, p.stderr)
        assert p.returncode in (0, 2, 3), (name, p.returncode, p.stderr)
        if p.returncode == 2:
            assert len(p.stderr.strip().splitlines()) == 1 and path.name in p.stderr, (name, p.stderr)
        else:
            res = json.loads(p.stdout)
            jsonschema.validate(res, SCHEMA)
            if res["status"] == "localized":   # only images that carry the scene may localize, and correctly
                dt, _ = pose_error(np.array(res["T_world_cam"]), T_gt)
                assert dt < 0.10, (name, dt)
        outcomes[name] = p.returncode
    for name in ("black.png", "white.png", "noise.png"):
        assert outcomes[name] == 3, (name, outcomes[name])
    for name in ("one_pixel.png", "truncated.png", "not_an_image.png"):
        assert outcomes[name] == 2, (name, outcomes[name])


def test_sequence_tracks_and_writes_kitti_and_tum_trajectories_past_a_bad_frame(corridor_map, tmp_path):
    """`--sequence`: frames in order, the previous pose as prior; a truncated frame in the
    middle is a named failed frame (the stream goes on); KITTI and TUM files hold the
    localized poses (what evo reads)."""
    from gsmap.io.images import write_rgb
    from gsmap.reloc.config import LocateConfig
    from gsmap.reloc.sequence import locate_sequence

    seq = tmp_path / "seq"
    seq.mkdir()
    poses = [make_T(so3_exp([0.0, np.radians(4.0), 0.0]), [0.45, -0.1, z]) for z in (7.1, 7.3, 7.5)]
    write_rgb(seq / "000000.png", render_query(corridor_map, poses[0]))
    write_rgb(seq / "000002.png", render_query(corridor_map, poses[1]))
    write_rgb(seq / "000003.png", render_query(corridor_map, poses[2]))
    good = (seq / "000000.png").read_bytes()
    (seq / "000001.png").write_bytes(good[: len(good) // 2])          # truncated: no IEND
    files = locate_sequence(corridor_map, seq, tmp_path / "out", LocateConfig(min_inliers=20, min_spread=0.05))
    results = json.loads(Path(files["results"]).read_text())
    assert [r["query"] for r in results] == ["000000.png", "000001.png", "000002.png", "000003.png"]
    bad = results[1]
    assert bad["status"] == "failed" and "000001.png" in bad["reason"] and bad["T_world_cam"] is None
    ok = [r for r in results if r["status"] == "localized"]
    assert len(ok) == 3, [r.get("reason") for r in results]
    assert results[2]["mode"] == "global" and results[3]["mode"] == "tracking"   # tracking restarts after the bad frame
    for r, T_gt in zip(ok, poses):
        dt, _ = pose_error(np.array(r["T_world_cam"]), T_gt)
        assert dt < 0.03, dt
    kitti = np.loadtxt(files["kitti"]).reshape(-1, 3, 4)
    tum = np.loadtxt(files["tum"]).reshape(-1, 8)
    assert kitti.shape == (3, 3, 4) and tum.shape == (3, 8)
    np.testing.assert_allclose(kitti[:, :, 3], tum[:, 1:4], atol=1e-6)
    np.testing.assert_allclose(kitti[:, :, 3], [np.array(r["T_world_cam"])[:3, 3] for r in ok], atol=1e-6)


def test_pipeline_without_baked_anchor_features_is_refused_with_the_command_to_fix_it(corridor_map):
    from gsmap.errors import InputError
    from gsmap.reloc.config import LocateConfig
    from gsmap.reloc.locate import LocateSession

    for cfg in (LocateConfig(fallback="orb+bf"), LocateConfig(features="orb+bf")):
        with pytest.raises(InputError) as e:
            LocateSession(corridor_map, cfg)
        assert "pipeline 'orb+bf' needs 'orb' anchor features" in str(e.value)
        assert "--features sift,xfeat,orb" in e.value.hint


def test_auto_fallback_is_xfeat_when_its_anchor_features_are_baked(corridor_map, tmp_path):
    from gsmap.anchors import AnchorConfig, bake_anchors
    from gsmap.reloc.config import LocateConfig
    from gsmap.reloc.locate import LocateSession

    names = lambda s: [p.name for p in s.pipelines]  # noqa: E731
    assert names(LocateSession(corridor_map, LocateConfig())) == ["sift+nn", "xfeat+lighterglue"]
    assert names(LocateSession(corridor_map, LocateConfig(fallback=""))) == ["sift+nn"]
    assert names(LocateSession(corridor_map, LocateConfig(features="xfeat"))) == ["xfeat+lighterglue"]
    sift_only = corridor.make_map(tmp_path / "MAP", n_frames=6)
    bake_anchors(sift_only, AnchorConfig(spacing=2.0, lateral=(0.0,), yaw=(0.0,), features=("sift+nn",)))
    assert names(LocateSession(sift_only, LocateConfig())) == ["sift+nn"]   # auto: nothing to fall back on
