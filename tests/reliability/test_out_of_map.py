"""Out-of-map and adversarial queries (issue 8), against the corridor map, where
views rendered from the map itself do localize (the control below, so a
`failed` means something): a corridor with another texture (another seed and
another block size), the map's own views mirrored left-right, frames and queries
of a highway drive (another preset) and of a town street, and the real KITTI
fixture images. None was taken in this map, so every `localized` answer is a
false positive: at least 99% must fail, and none may localize. Queries from drives
are given their own camera's K (as `--intrinsics` would).

A corridor with the map's geometry and block grid but other block colours is
another case: its walls' block edges are the map's own edges, so a pipeline that
matches structure (XFeat, the default fallback) may localize it, and then only
the true pose is acceptable (a repainted street is still the street)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from reliability_fixtures import corridor, render_corridor, synth_drive

from gsmap.geometry import make_T, pose_error, so3_exp

# Along the corridor, off the mapping path (lateral, height, yaw): the control views, rendered at twice
# the map's size (320x128, K scaled) as in test_query_images.py.
POSES = [make_T(so3_exp([0.0, np.radians(yaw), 0.0]), [x, y, z])
         for x, y, z, yaw in [(0.0, 0.0, 6.0, 0.0), (0.0, 0.0, 8.0, 0.0), (0.5, 0.0, 5.0, 2.0), (-0.5, 0.1, 9.0, -2.0),
                              (0.3, -0.1, 7.0, 0.0), (0.0, 0.0, 10.0, 3.0), (-0.3, 0.0, 4.0, 0.0),
                              (0.2, 0.0, 11.0, -3.0)]]


def _drive_inputs(drive_dir: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """(image, its K) of every frame and query of a drive."""
    from gsmap.io.images import read_rgb
    from gsmap.kitti import read_drive

    d = read_drive(drive_dir)
    files = [f.image_path for f in d.frames] + sorted((Path(drive_dir) / "queries").glob("*.png"))
    return [(read_rgb(p), d.K) for p in files]


def _run(session, inputs: dict[str, list]) -> dict:
    """Locate every (image, K or None); per group: tried, failed, false positives, failure reasons."""
    out = {}
    for group, items in inputs.items():
        failed, fps, reasons = 0, [], {}
        for i, (img, K) in enumerate(items):
            res = session.locate(img, K=K, query_name=f"{group}/{i}")
            if res["status"] == "localized":
                fps.append(res["query"])
            else:
                failed += 1
                key = (res["reason"] or "?").split(":")[0].split("(")[0].strip()[:40]
                reasons[key] = reasons.get(key, 0) + 1
        out[group] = {"tried": len(items), "failed": failed, "false_positives": fps, "reasons": reasons}
    return out


def _check(summary: dict) -> None:
    print(json.dumps(summary))
    tried = sum(g["tried"] for g in summary.values())
    failed = sum(g["failed"] for g in summary.values())
    assert failed >= math.ceil(0.99 * tried), summary
    assert not [fp for g in summary.values() for fp in g["false_positives"]], summary


@pytest.fixture(scope="module")
def session(corridor_map):
    from gsmap.reloc.locate import LocateSession

    return LocateSession(corridor_map)


def test_control_views_of_the_map_localize(session, corridor_map):
    ok = 0
    for T in POSES:
        res = session.locate(render_corridor(corridor_map, T, scale=2) / np.float32(255.0), query_name="control")
        if res["status"] == "localized":
            assert pose_error(np.array(res["T_world_cam"]), T)[0] < 0.10     # and never a wrong pose
            ok += 1
    print(f"control: {ok} of {len(POSES)} views of the map localized")
    assert ok >= len(POSES) // 2, ok


def test_other_texture_mirrored_other_preset_and_other_street_fail(session, corridor_map, tmp_path):
    other = corridor.make_map(tmp_path / "OTHER", n_frames=16, seed=1, cell_m=0.7)   # other texture and blocks
    retextured = [(render_corridor(other, T, scale=2) / np.float32(255.0), None) for T in POSES]
    mirrored = [(np.ascontiguousarray(render_corridor(corridor_map, T, scale=2)[:, ::-1]) / np.float32(255.0), None)
                for T in POSES]
    summary = _run(session, {
        "corridor, other texture (seed 1, 0.7 m blocks)": retextured,
        "own views mirrored": mirrored,
        "highway drive (other preset)": _drive_inputs(synth_drive(tmp_path / "hw", "highway", frames=12, queries=4)),
        "town drive (other scene)": _drive_inputs(synth_drive(tmp_path / "town", "town", seed=5, frames=12, queries=4)),
    })
    assert sum(g["tried"] for g in summary.values()) >= 40
    _check(summary)


@pytest.mark.realdata
def test_real_kitti_images_fail(session, shared_data):
    from gsmap.io.images import read_rgb
    from gsmap.kitti import read_drive

    drives = sorted({p.parent.parent.parent for p in (shared_data / "kitti_raw").rglob("image_02/data/*.png")})
    if not drives:
        pytest.skip("no KITTI raw images in the fixtures")
    items = []
    for d in drives:
        drive = read_drive(d)
        items += [(read_rgb(f.image_path), drive.K) for f in drive.frames]
    summary = _run(session, {"real KITTI raw (image_02)": items})
    assert summary["real KITTI raw (image_02)"]["tried"] >= 20
    _check(summary)


def test_repainted_corridor_fails_or_gives_the_true_pose(session, tmp_path):
    repainted = corridor.make_map(tmp_path / "REPAINTED", n_frames=16, seed=1)   # same blocks, other colours
    outcomes = []
    for T in POSES:
        res = session.locate(render_corridor(repainted, T, scale=2) / np.float32(255.0), query_name="repainted")
        if res["status"] == "localized":
            err = pose_error(np.array(res["T_world_cam"]), T)[0]
            assert err < 0.10, f"repainted corridor localized {100 * err:.1f} cm from its true pose"
        outcomes.append(res["status"])
    print(f"repainted corridor: {outcomes.count('localized')} of {len(POSES)} localized (at the true pose)")
