"""triangulate_drive on a tiny synthetic drive; the sfm localizer on a held-out frame; bad input."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pycolmap
import pytest

from gsmap.errors import InputError
from gsmap.geometry import pose_error
from gsmap.io.exr import read_depth_exr
from gsmap.sfm import SfmSession, TriangulateConfig, load_point_map, load_points, triangulate_drive
from gsmap.sfm.pairs import read_pairs

from sfm_fixtures import HELD_OUT


def test_model_matches_the_drive(tiny_drive, tiny_points):
    cfg = json.loads((tiny_points / "config.json").read_text())
    mapping = [f for f in tiny_drive.frames if f.index != HELD_OUT]
    assert cfg["extractor"] == "sift" and cfg["frames"] == [f.index for f in mapping]
    rec = pycolmap.Reconstruction(str(tiny_points / "sparse"))
    assert rec.num_images() == len(mapping) and rec.num_points3D() > 30
    for im in rec.images.values():
        f = mapping[im.image_id - 1]
        assert im.name == f.image_path.name
        assert np.allclose(im.projection_center(), f.T_world_cam[:3, 3], atol=1e-9)
    xyz, rgb, err = load_points(tiny_points)
    assert xyz.shape == (rec.num_points3D(), 3) and rgb.shape == xyz.shape and np.all(err <= 2.0)
    stats = json.loads((tiny_points / "stats.json").read_text())
    assert stats["points"] == len(xyz)
    names = {f.image_path.name for f in mapping}
    assert read_pairs(tiny_points / "pairs.txt") and all(a in names and b in names
                                                        for a, b in read_pairs(tiny_points / "pairs.txt"))
    import open3d as o3d

    assert len(o3d.io.read_point_cloud(str(tiny_points / "points.ply")).points) == len(xyz)


def test_points_lie_on_the_true_surfaces(tiny_drive, tiny_points):
    """Each point's depth in each observing camera against the ground-truth depth
    (best of the 3x3 pixels around its projection: keypoints sit on edges)."""
    from gsmap.sfm.model import observation_depth_errors

    pm = load_point_map(tiny_points)
    gt = tiny_drive.gt_dir / "depth"
    rel = observation_depth_errors(pm, lambda name: read_depth_exr(gt / name.replace(".png", ".exr")))
    assert len(rel) > 60
    assert np.median(rel) < 0.03          # 310x94 pixels: 1 px is ~1% of depth at 15 m
    assert np.mean(rel < 0.10) > 0.7       # measured 0.74 at this size (see the report: edge keypoints)


def test_sfm_localizes_a_held_out_frame(tiny_drive, tiny_points):
    import jsonschema

    from gsmap.reloc.config import LocateConfig

    session = SfmSession(tiny_points, LocateConfig(min_inliers=12))
    f = tiny_drive.frames[HELD_OUT]
    res = session.locate(tiny_drive.load_image(f), query_name=f.image_path.name)
    schema = json.loads(_schema_path().read_text())
    jsonschema.validate(res, schema)
    assert res["status"] == "localized", res["reason"]
    te, re = pose_error(np.array(res["T_world_cam"]), f.T_world_cam)
    assert te < 0.05 and np.degrees(re) < 0.5
    assert res["retrieved"] and res["inliers"] >= 12
    # retrieval picks a mapping neighbour of the held-out frame first
    first = res["retrieved"][0]["anchor"]
    assert first in {tiny_drive.frames[HELD_OUT - 1].image_path.name, tiny_drive.frames[HELD_OUT + 1].image_path.name}


def test_featureless_query_fails_instead_of_guessing(tiny_drive, tiny_points):
    session = SfmSession(tiny_points)
    grey = np.full((tiny_drive.height, tiny_drive.width, 3), 0.5, np.float32)
    res = session.locate(grey)
    assert res["status"] == "failed" and res["T_world_cam"] is None and res["reason"]


def test_query_with_another_extractor_is_refused(tiny_points):
    from gsmap.reloc.config import LocateConfig

    with pytest.raises(InputError, match="triangulated with 'sift'"):
        SfmSession(tiny_points, LocateConfig(features="orb+bf"))


def test_drive_without_valid_poses_is_an_input_error(tiny_drive, tmp_path):
    bad = list(tiny_drive.frames)
    T = bad[2].T_world_cam.copy()
    T[0, 3] = np.nan
    bad[2] = replace(bad[2], T_world_cam=T)
    with pytest.raises(InputError, match="no valid camera pose"):
        triangulate_drive(replace(tiny_drive, frames=bad), tmp_path / "p")
    with pytest.raises(InputError, match="at least 2 frames"):
        triangulate_drive(tiny_drive.subset([0]), tmp_path / "p")
    with pytest.raises(InputError, match="no image pairs"):
        triangulate_drive(tiny_drive, tmp_path / "p", TriangulateConfig(max_pair_dist=0.01))
    assert not (tmp_path / "p" / "sparse").exists()


def test_existing_model_is_kept_without_overwrite(tiny_drive, tiny_points):
    with pytest.raises(InputError, match="already holds"):
        triangulate_drive(tiny_drive, tiny_points)


def _schema_path():
    from pathlib import Path

    return Path(__file__).resolve().parents[2] / "schemas" / "locate_result.schema.json"
