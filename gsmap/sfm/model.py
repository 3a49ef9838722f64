"""The triangulated point map on disk, and back.

POINTS/
  sparse/              pycolmap Reconstruction (COLMAP binary, or text): one PINHOLE
                       camera, one image per mapping frame with cam_from_world =
                       the drive's T_cam_world, points3D with tracks. COLMAP's pixel
                       centres are at .5, gsmap's at integers: keypoints and the
                       principal point are written +0.5 and read back -0.5.
  points.ply           the points as a coloured PLY cloud (x y z float, red green blue uchar)
  features/<ex>.h5     local features of the mapping images (hloc layout; point2D idx = keypoint idx)
  pairs.txt            the matched image pairs (hloc format)
  config.json          the resolved TriangulateConfig (+ drive and frames)
  stats.json           counts, track lengths, errors, timings

pycolmap is imported here (model I/O) and in gsmap.reloc.pnp (PnP) only.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsmap.errors import InputError
from gsmap.io.atomic import atomic_path

SPARSE = "sparse"
PLY = "points.ply"


def _rigid(T_cam_world: np.ndarray):
    import pycolmap

    return pycolmap.Rigid3d(np.ascontiguousarray(T_cam_world[:3, :4], dtype=np.float64))


def build_reconstruction(K: np.ndarray, width: int, height: int, names: list[str], T_cam_world: np.ndarray,
                         keypoints: list[np.ndarray], xyz: np.ndarray, rgb: np.ndarray,
                         obs_point: np.ndarray, obs_image: np.ndarray, obs_kp: np.ndarray):
    """A pycolmap.Reconstruction of the mapping images [C] and points [N] with tracks
    (observation t: point obs_point[t] seen as keypoint obs_kp[t] of image obs_image[t])."""
    import pycolmap

    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera(model="PINHOLE", width=int(width), height=int(height), camera_id=1,
                          params=[K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5])
    rec.add_camera_with_trivial_rig(cam)
    for i, name in enumerate(names):
        kp = np.asarray(keypoints[i], np.float64).reshape(-1, 2) + 0.5
        img = pycolmap.Image(name=name, keypoints=kp, camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(img, _rigid(T_cam_world[i]))
    order = np.argsort(obs_point, kind="stable")
    _, starts, counts = np.unique(obs_point[order], return_index=True, return_counts=True)
    for p in range(len(xyz)):
        track = pycolmap.Track()
        for t in order[starts[p]:starts[p] + counts[p]]:
            track.add_element(int(obs_image[t]) + 1, int(obs_kp[t]))
        rec.add_point3D(np.asarray(xyz[p], np.float64), track, np.asarray(rgb[p], np.uint8))
    rec.update_point_3d_errors()
    return rec


def write_reconstruction(rec, folder: str | Path, *, binary: bool = True) -> Path:
    """Write `rec` to `folder` (replaced as a whole: written next to it, then renamed)."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
    try:
        rec.write_binary(str(tmp)) if binary else rec.write_text(str(tmp))
        if folder.exists():
            old = folder.with_name(f".{folder.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(folder, old)
            os.replace(tmp, folder)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def write_ply(path: str | Path, xyz: np.ndarray, rgb: np.ndarray) -> Path:
    """Binary little-endian PLY point cloud: x y z float32, red green blue uchar."""
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    rgb = np.asarray(rgb, np.uint8).reshape(-1, 3)
    rec = np.zeros(len(xyz), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                     ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    rec["x"], rec["y"], rec["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rec["red"], rec["green"], rec["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    header = ("ply\nformat binary_little_endian 1.0\ncomment gsmap triangulated points (world frame, metres)\n"
              f"element vertex {len(xyz)}\nproperty float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(header.encode("ascii"))
            fh.write(rec.tobytes())
    return Path(path)


@dataclass
class PointMap:
    """A triangulated model in gsmap conventions."""

    root: Path
    K: np.ndarray                      # [3,3] pixel centres at integers
    width: int
    height: int
    names: list[str]                   # mapping image names (feature groups), [C]
    T_world_cam: np.ndarray            # [C,4,4]
    xyz: np.ndarray                    # [N,3] float64 world
    rgb: np.ndarray                    # [N,3] uint8
    errors: np.ndarray                 # [N] mean reprojection error (px)
    point_of_keypoint: list[np.ndarray]  # per image: [n_kp] int64 index into xyz, -1 without a point
    config: dict

    @property
    def extractor(self) -> str:
        """Name of the extractor whose features/<name>.h5 holds the mapping features."""
        if "extractor" not in self.config:
            raise InputError("config.json does not name the extractor", self.root / "config.json")
        return str(self.config["extractor"])


def _sparse_dir(points_dir: Path) -> Path:
    """POINTS/sparse, or POINTS itself when it is a COLMAP model folder."""
    for cand in (points_dir / SPARSE, points_dir):
        if (cand / "images.bin").is_file() or (cand / "images.txt").is_file():
            return cand
    raise InputError("no triangulated model (sparse/images.bin or images.txt)", points_dir,
                     "run `gsmap triangulate DRIVE -o POINTS`")


def read_reconstruction(points_dir: str | Path):
    """The pycolmap.Reconstruction of a points folder (or of a COLMAP model folder)."""
    import pycolmap

    d = _sparse_dir(Path(points_dir))
    try:
        return pycolmap.Reconstruction(str(d))
    except Exception as e:  # pycolmap raises RuntimeError / ValueError on corrupt files
        raise InputError(f"not a readable COLMAP model ({type(e).__name__}: {str(e).splitlines()[0][:120]})",
                         d) from None


def load_point_map(points_dir: str | Path) -> PointMap:
    """Read POINTS/ (as triangulate_drive writes it) into gsmap conventions."""
    points_dir = Path(points_dir)
    if not points_dir.is_dir():
        raise InputError("points folder not found", points_dir)
    cfg_path = points_dir / "config.json"
    try:
        config = json.loads(cfg_path.read_text()) if cfg_path.is_file() else {}
    except ValueError as e:
        raise InputError(f"config.json is not valid JSON ({e})", cfg_path) from None
    rec = read_reconstruction(points_dir)
    cams = list(rec.cameras.values())
    if len(cams) != 1 or cams[0].model_name not in ("PINHOLE", "SIMPLE_PINHOLE"):
        raise InputError("expected one PINHOLE camera in the model", points_dir)
    cam = cams[0]
    K = np.asarray(cam.calibration_matrix(), np.float64)
    K[0, 2] -= 0.5
    K[1, 2] -= 0.5
    image_ids = sorted(rec.images)
    names, poses, p_of_kp = [], [], []
    pid_list = sorted(rec.points3D)
    dense = {pid: i for i, pid in enumerate(pid_list)}
    for iid in image_ids:
        im = rec.image(iid)
        names.append(im.name)
        T = np.eye(4)
        T[:3, :4] = np.asarray(im.cam_from_world().matrix())
        poses.append(np.linalg.inv(T))
        arr = np.full(im.num_points2D(), -1, np.int64)
        p_of_kp.append(arr)
    row_of_image = {iid: k for k, iid in enumerate(image_ids)}
    xyz = np.zeros((len(pid_list), 3))
    rgb = np.zeros((len(pid_list), 3), np.uint8)
    err = np.zeros(len(pid_list))
    for pid, i in dense.items():
        p = rec.points3D[pid]
        xyz[i] = p.xyz
        rgb[i] = p.color
        err[i] = p.error
        for e in p.track.elements:
            p_of_kp[row_of_image[e.image_id]][e.point2D_idx] = i
    return PointMap(points_dir, K, int(cam.width), int(cam.height), names,
                    np.array(poses).reshape(-1, 4, 4), xyz, rgb, err, p_of_kp, config)


def load_points(points_dir: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The trainer's LiDAR-free initialisation: (xyz [N,3] float64 world, rgb [N,3] uint8,
    mean reprojection error [N] px) of a triangulated points folder."""
    rec = read_reconstruction(points_dir)
    n = rec.num_points3D()
    xyz = np.zeros((n, 3))
    rgb = np.zeros((n, 3), np.uint8)
    err = np.zeros(n)
    for i, p in enumerate(rec.points3D.values()):
        xyz[i], rgb[i], err[i] = p.xyz, p.color, p.error
    return xyz, rgb, err


def observation_depth_errors(pm: PointMap, depth_of_image) -> np.ndarray:
    """Relative depth error |z - D| / D of every observation of the point map against a
    reference depth: depth_of_image(name) -> [H,W] z-depth (inf = none) or None to skip
    the image. The best of the 3x3 pixels around the projection counts (keypoints sit on
    edges, where one pixel can jump to the background). -> [M] (inf: no finite depth)."""
    rel = []
    for c, name in enumerate(pm.names):
        D = depth_of_image(name)
        if D is None:
            continue
        idx = pm.point_of_keypoint[c][pm.point_of_keypoint[c] >= 0]
        T = np.linalg.inv(pm.T_world_cam[c])
        pc = pm.xyz[idx] @ T[:3, :3].T + T[:3, 3]
        uv = pc[:, :2] / pc[:, 2:] * [pm.K[0, 0], pm.K[1, 1]] + pm.K[:2, 2]
        ij = np.rint(uv).astype(int)
        best = np.full(len(pc), np.inf)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                d = D[np.clip(ij[:, 1] + dy, 0, D.shape[0] - 1), np.clip(ij[:, 0] + dx, 0, D.shape[1] - 1)]
                with np.errstate(invalid="ignore"):  # inf / inf where there is no depth: masked out
                    best = np.minimum(best, np.where(np.isfinite(d), np.abs(pc[:, 2] - d) / d, np.inf))
        rel.append(best)
    return np.concatenate(rel) if rel else np.zeros(0)
