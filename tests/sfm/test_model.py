"""The reconstruction folder opens in pycolmap with the input poses; PLY readable."""
from __future__ import annotations

import numpy as np
import pycolmap
import pytest

from gsmap.errors import InputError
from gsmap.geometry import invert_T, make_T, so3_exp
from gsmap.sfm.model import build_reconstruction, load_point_map, load_points, write_ply, write_reconstruction

K = np.array([[200.0, 0, 99.0], [0, 210.0, 49.5], [0, 0, 1]])


def _model():
    rng = np.random.default_rng(0)
    T_world_cam = np.array([make_T(so3_exp(rng.normal(0, 0.05, 3)), np.array([0.3 * i, 0.0, 1.0 * i]))
                            for i in range(3)])
    T_cam_world = np.array([invert_T(T) for T in T_world_cam])
    xyz = np.column_stack([rng.uniform(-3, 3, 4), rng.uniform(-1, 1, 4), rng.uniform(8, 12, 4)])
    kps, o_pt, o_im, o_kp = [], [], [], []
    for c in range(3):
        pc = xyz @ T_cam_world[c, :3, :3].T + T_cam_world[c, :3, 3]
        uv = pc[:, :2] / pc[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
        extra = rng.uniform(0, 100, (5, 2))                      # keypoints without a 3D point
        kps.append(np.vstack([extra, uv]))
        for p in range(4):
            if not (c == 2 and p == 3):                          # point 3 seen by images 0, 1 only
                o_pt.append(p), o_im.append(c), o_kp.append(5 + p)
    rgb = rng.integers(0, 256, (4, 3)).astype(np.uint8)
    return T_world_cam, T_cam_world, xyz, rgb, kps, np.array(o_pt), np.array(o_im), np.array(o_kp)


@pytest.mark.parametrize("binary", [True, False])
def test_model_opens_in_pycolmap_with_the_input_poses(tmp_path, binary):
    T_world_cam, T_cam_world, xyz, rgb, kps, o_pt, o_im, o_kp = _model()
    names = ["a.png", "b.png", "c.png"]
    rec = build_reconstruction(K, 200, 100, names, T_cam_world, kps, xyz, rgb, o_pt, o_im, o_kp)
    write_reconstruction(rec, tmp_path / "sparse", binary=binary)
    assert (tmp_path / "sparse" / ("images.bin" if binary else "images.txt")).is_file()

    r = pycolmap.Reconstruction(str(tmp_path / "sparse"))
    assert (r.num_cameras(), r.num_images(), r.num_points3D(), r.num_reg_images()) == (1, 3, 4, 3)
    cam = r.cameras[1]
    # COLMAP centres at .5: the principal point comes out shifted
    assert np.allclose(cam.params, [200.0, 210.0, 99.5, 50.0])
    for iid in sorted(r.images):
        im = r.image(iid)
        assert im.name == names[iid - 1]
        T = np.eye(4)
        T[:3] = im.cam_from_world().matrix()
        assert np.allclose(T, T_cam_world[iid - 1], atol=1e-9)
        assert np.allclose(im.projection_center(), T_world_cam[iid - 1][:3, 3], atol=1e-9)
        assert im.num_points2D() == 9 and im.num_points3D == (3 if iid == 3 else 4)
    # the observations reproject (COLMAP pixels) onto the stored keypoints: < 1e-6 px
    assert r.compute_mean_reprojection_error() < 1e-6
    lengths = sorted(len(p.track.elements) for p in r.points3D.values())
    assert lengths == [2, 3, 3, 3]

    pm = load_point_map(tmp_path)
    assert np.allclose(pm.K, K) and (pm.width, pm.height) == (200, 100)
    assert np.allclose(pm.T_world_cam, T_world_cam, atol=1e-9)
    for c in range(3):
        for p in range(4):
            idx = pm.point_of_keypoint[c][5 + p]
            if c == 2 and p == 3:
                assert idx == -1
            else:
                assert np.allclose(pm.xyz[idx], xyz[p]) and np.array_equal(pm.rgb[idx], rgb[p])
        assert np.all(pm.point_of_keypoint[c][:5] == -1)
    xyz2, rgb2, err = load_points(tmp_path)
    assert xyz2.shape == (4, 3) and rgb2.dtype == np.uint8 and np.all(err < 1e-6)


def test_rewriting_replaces_the_model(tmp_path):
    T_world_cam, T_cam_world, xyz, rgb, kps, o_pt, o_im, o_kp = _model()
    rec = build_reconstruction(K, 200, 100, list("abc"), T_cam_world, kps, xyz, rgb, o_pt, o_im, o_kp)
    write_reconstruction(rec, tmp_path / "sparse")
    keep = o_pt < 2
    rec2 = build_reconstruction(K, 200, 100, list("abc"), T_cam_world, kps, xyz[:2], rgb[:2], o_pt[keep],
                                o_im[keep], o_kp[keep])
    write_reconstruction(rec2, tmp_path / "sparse")
    assert pycolmap.Reconstruction(str(tmp_path / "sparse")).num_points3D() == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sparse"]          # no temp folders left


def test_ply_is_readable_by_open3d_and_trimesh(tmp_path):
    import open3d as o3d
    import trimesh

    rng = np.random.default_rng(4)
    xyz = rng.normal(0, 10, (50, 3))
    rgb = rng.integers(0, 256, (50, 3)).astype(np.uint8)
    p = write_ply(tmp_path / "points.ply", xyz, rgb)
    pc = o3d.io.read_point_cloud(str(p))
    assert np.allclose(np.asarray(pc.points), xyz, atol=1e-4)
    assert np.allclose(np.asarray(pc.colors) * 255, rgb, atol=0.6)
    tm = trimesh.load(p)
    assert np.allclose(np.asarray(tm.vertices), xyz, atol=1e-4)
    assert np.array_equal(np.asarray(tm.colors)[:, :3], rgb)


def test_missing_or_corrupt_model_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="no triangulated model"):
        load_point_map(tmp_path)
    (tmp_path / "sparse").mkdir()
    (tmp_path / "sparse" / "images.bin").write_bytes(b"garbage")
    (tmp_path / "sparse" / "cameras.bin").write_bytes(b"\x01")
    (tmp_path / "sparse" / "points3D.bin").write_bytes(b"")
    with pytest.raises(InputError):
        load_point_map(tmp_path)
