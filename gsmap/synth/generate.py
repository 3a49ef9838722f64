"""`synthesize`: a procedural street drive written as a KITTI raw day folder,
with ground truth and a query set."""
from __future__ import annotations

import logging
import shutil
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import invert_T
from gsmap.io.atomic import atomic_write_json, atomic_write_text
from gsmap.io.exr import write_depth_exr
from gsmap.io.images import write_mask, write_rgb
from gsmap.synth import calib as C
from gsmap.synth.config import PRESETS, SynthConfig
from gsmap.synth.layout import make_layout
from gsmap.synth.oxts import DATAFORMAT, format_oxts_line, oxts_records, rpy_from_R
from gsmap.synth.queries import query_specs, varied_traffic
from gsmap.synth.render import ActorScene, Caster, actor_mesh, lidar_directions, render_camera, render_lidar
from gsmap.synth.tracklets import Tracklet, TrackletPose, occlusion_truncation, tracklets_xml
from gsmap.synth.writer import poses_text, write_timestamps, write_uint16_png, write_velodyne_bin

log = logging.getLogger("gsmap.synth")

GENERATOR_VERSION = "gsmap-synth 1.0"
DATE = "2011_09_26"
DRIVE_NAME = f"{DATE}_drive_0001_sync"
CALIB_FILES = ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt")


def _check(cfg: SynthConfig) -> None:
    if cfg.preset not in PRESETS:
        raise InputError(f"unknown synth preset '{cfg.preset}'", hint=f"choose one of: {', '.join(PRESETS)}")
    if cfg.frames < 1 or cfg.frames > 100000:
        raise InputError(f"frames must be between 1 and 100000, got {cfg.frames}")
    if not 0.05 <= cfg.scale <= 4.0:
        raise InputError(f"scale must be between 0.05 and 4, got {cfg.scale}")
    if cfg.supersample < 1 or cfg.supersample > 4:
        raise InputError(f"supersample must be 1..4, got {cfg.supersample}")
    if cfg.fps <= 0 or cfg.speed_mps < 0:
        raise InputError("fps must be positive and speed_mps non-negative")


def _prepare_out(out_dir: Path, overwrite: bool) -> Path:
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError("output path exists and is not a folder", out_dir)
    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        raise InputError("output folder exists and is not empty", out_dir, "pass --overwrite to replace it")
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out_dir / f".{DRIVE_NAME}.partial"
    if tmp.exists():
        shutil.rmtree(tmp)
    return tmp


def _tracklet_range(cfg: SynthConfig) -> float:
    return cfg.lidar_max_range + 10.0


def synthesize(out_dir: str | Path, config: SynthConfig, overwrite: bool = False, progress: bool = True) -> Path:
    """Write a synthetic KITTI raw drive into the day folder `out_dir`.

    Returns the drive folder `out_dir/2011_09_26_drive_0001_sync`. The drive is
    written into a hidden folder and renamed into place at the end, so a
    crashed run never leaves a drive that looks whole.
    """
    from gsmap.progress import bar

    cfg = config
    _check(cfg)
    out_dir = Path(out_dir)
    tmp = _prepare_out(out_dir, overwrite)
    layout = make_layout(cfg)
    calib = C.kitti_calib(cfg.scale)
    W, H, K = calib.width, calib.height, calib.K
    times = frame_times(cfg)
    T_imu_cam = invert_T(calib.T_cam2_imu)
    T_imu_velo = calib.T_imu_velo
    T_G_imu = np.array([layout.T_G_imu(t) for t in times])
    T_G_cam = T_G_imu @ T_imu_cam
    T_G_velo = T_G_imu @ T_imu_velo
    T_world_G = invert_T(T_G_cam[0])

    # instances: actors that come within sensor range (ids in tracklet order)
    rng_r = _tracklet_range(cfg)
    instances = []   # (id, actor, frames)
    for a in layout.actors:
        d = np.linalg.norm(a.positions(layout.road, times) - T_G_velo[:, :2, 3], axis=1)
        near = np.nonzero(d < rng_r)[0]
        if len(near):
            instances.append((len(instances), a, np.arange(near.min(), near.max() + 1)))
    active = [(i, a) for i, a, _ in instances]
    caster = Caster(layout)
    caster.set_shadow_casters(actor_mesh(layout, [(i, a) for i, a in active if not a.moving], 0.0))
    azi = max(8, int(round(cfg.lidar_azimuth_steps * cfg.scale)))
    lidar_dirs = lidar_directions(cfg.lidar_beams, azi)
    moving_ids = np.array([i for i, a in active if a.moving] + [-2], np.int32)

    drive = tmp
    names = [f"{i:010d}" for i in range(cfg.frames)]
    for sub in ("image_02/data", "velodyne_points/data", "oxts/data", "sky_mask_02/data", "dynamic_mask_02/data",
                "gt/depth", "gt/instance_mask", "gt/lidar_instance", "queries"):
        (drive / sub).mkdir(parents=True, exist_ok=True)
    poses_by_inst: dict[int, dict[int, TrackletPose]] = {i: {} for i, _, _ in instances}
    pool = ThreadPoolExecutor(max_workers=2)
    pending = []
    n_queries = cfg.queries if cfg.queries > 0 else max(2, cfg.frames // 3)
    pbar = bar(total=cfg.frames + n_queries, desc=f"synth {cfg.preset}") if progress else None
    def render_frame(i: int):
        acts = ActorScene.of(actor_mesh(layout, active, float(times[i])))
        cam = render_camera(caster, acts, T_G_cam[i], K, W, H, cfg.supersample, cfg.shadows, cfg.adaptive_aa)
        scan = render_lidar(caster, acts, T_G_velo[i], lidar_dirs, cfg.lidar_max_range)
        return cam, scan

    workers = ThreadPoolExecutor(max_workers=cfg.threads)
    for i, (cam, scan) in enumerate(_ordered(workers, render_frame, range(cfg.frames), 2 * cfg.threads)):
        t = times[i]
        inst_mask = (cam.instance + 1).astype(np.uint16)
        dyn = np.isin(cam.instance, moving_ids)
        n = names[i]
        pending += [
            pool.submit(write_rgb, drive / "image_02/data" / f"{n}.png", cam.rgb),
            pool.submit(write_mask, drive / "sky_mask_02/data" / f"{n}.png", cam.sky),
            pool.submit(write_mask, drive / "dynamic_mask_02/data" / f"{n}.png", dyn),
            pool.submit(write_depth_exr, drive / "gt/depth" / f"{n}.exr", cam.depth),
            pool.submit(write_uint16_png, drive / "gt/instance_mask" / f"{n}.png", inst_mask),
            pool.submit(write_velodyne_bin, drive / "velodyne_points/data" / f"{n}.bin", scan.points),
            pool.submit(_write_labels, drive / "gt/lidar_instance" / f"{n}.bin", scan.instance),
        ]
        T_velo_G = invert_T(T_G_velo[i])
        T_cam_G = invert_T(T_G_cam[i])
        px_count = np.bincount(cam.instance.ravel() + 1, minlength=len(instances) + 1)
        for inst_id, a, frames in instances:
            if i < frames[0] or i > frames[-1]:
                continue
            T_G_obj = a.pose(layout.road, float(t))
            T_velo_obj = T_velo_G @ T_G_obj
            rx, ry, rz = rpy_from_R(T_velo_obj[:3, :3])
            occl, trunc = occlusion_truncation(a.size, T_cam_G @ T_G_obj, K, W, H,
                                      int(px_count[inst_id + 1]))
            poses_by_inst[inst_id][i] = TrackletPose(*T_velo_obj[:3, 3], rx, ry, rz, occl, trunc)
        if pbar is not None:
            pbar.update(1)
        pending = _drain(pending)

    # oxts, timestamps, tracklets, ground truth
    lat0, lon0, alt0 = _gnss_origin(cfg.seed)
    recs = oxts_records(layout.T_G_imu, times, lat0, lon0, alt0)
    for i, n in enumerate(names):
        atomic_write_text(drive / "oxts/data" / f"{n}.txt", format_oxts_line(recs[i]))
    atomic_write_text(drive / "oxts/dataformat.txt", DATAFORMAT)
    for sub in ("image_02", "oxts", "velodyne_points"):
        write_timestamps(drive / sub / "timestamps.txt", times)
    write_timestamps(drive / "velodyne_points/timestamps_start.txt", times - 0.05)
    write_timestamps(drive / "velodyne_points/timestamps_end.txt", times + 0.05)
    tracklets = []
    for inst_id, a, frames in instances:
        l, w, h = a.size
        tracklets.append(Tracklet(a.label, h, w, l, int(frames[0]), [poses_by_inst[inst_id][f] for f in frames]))
    atomic_write_text(drive / "tracklet_labels.xml", tracklets_xml(tracklets))
    T_world_cam = T_world_G @ T_G_cam
    atomic_write_text(drive / "gt/poses.txt", poses_text(T_world_cam))

    # queries
    qrng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x0E11]))
    specs = query_specs(layout, times, T_imu_cam, qrng)
    qrows, q_T = [], []
    centres = T_world_cam[:, :3, 3]
    def render_query(q):
        if q.traffic:
            q_actors, params = varied_traffic(layout, active, q, np.random.default_rng(
                np.random.SeedSequence([cfg.seed, 0x0E12, int(q.name[1:])])))
            qc = Caster(layout, params, static_scene=caster.static_scene)
            qc.set_shadow_casters(actor_mesh(layout, [(i, a) for i, a in q_actors if not a.moving], 0.0))
        else:
            q_actors, qc = active, caster
        acts = ActorScene.of(actor_mesh(layout, q_actors, q.time))
        return render_camera(qc, acts, q.T_G_cam, K, W, H, cfg.supersample, cfg.shadows, cfg.adaptive_aa).rgb

    for q, img in zip(specs, _ordered(workers, render_query, specs, 2 * cfg.threads)):
        if q.exposure_gain is not None:
            img = np.clip(q.exposure_gain * np.power(img, q.gamma), 0.0, 1.0)
        pending.append(pool.submit(write_rgb, drive / "queries" / f"{q.name}.png", img))
        Tw = T_world_G @ q.T_G_cam
        q_T.append(Tw)
        nearest = int(np.argmin(np.linalg.norm(centres - Tw[:3, 3], axis=1)))
        qrows.append({
            "name": q.name, "image": f"{q.name}.png", "time": round(float(q.time), 9), "T_world_cam": Tw.tolist(),
            "lateral_offset_m": q.lateral_m, "yaw_offset_deg": q.yaw_deg,
            "variations": {"traffic": q.traffic, "exposure": q.exposure_gain is not None,
                           "exposure_gain": q.exposure_gain, "gamma": q.gamma},
            "nearest_frame": nearest,
            "distance_to_nearest_frame_m": float(np.linalg.norm(centres[nearest] - Tw[:3, 3])),
        })
        if pbar is not None:
            pbar.update(1)
    atomic_write_text(drive / "queries/poses.txt", poses_text(np.array(q_T)) if q_T else "")
    atomic_write_json(drive / "queries/queries.json", {
        "drive": DRIVE_NAME, "world": "camera 2 (image_02) at frame 0", "K": K.tolist(), "width": W, "height": H,
        "queries": qrows})

    scene = {
        "generator": GENERATOR_VERSION, "preset": cfg.preset, "seed": cfg.seed, "scale": cfg.scale,
        "frames": cfg.frames, "width": W, "height": H, "K": K.tolist(),
        "gnss_origin": {"lat": lat0, "lon": lon0, "alt": alt0},
        "world": "camera 2 (image_02) at frame 0; gt/poses.txt holds T_world_cam per frame (KITTI odometry format)",
        "instance_mask": "gt/instance_mask/*.png uint16: tracklet index + 1, 0 = static scene or sky",
        "lidar_instance": "gt/lidar_instance/*.bin uint16 per point of velodyne_points: tracklet index + 1, 0 = static",
        "depth": "gt/depth/*.exr float32 z-depth (m) of the pixel-centre ray, +inf = sky",
        "lidar": {"beams": cfg.lidar_beams, "azimuth_steps": azi, "elevation_deg": [2.0, -24.8],
                  "max_range_m": cfg.lidar_max_range, "motion_compensated": True},
        "path_length_m": float(np.linalg.norm(np.diff(centres, axis=0), axis=1).sum()) if len(centres) > 1 else 0.0,
        "instances": [{"id": i, "class": a.label, "moving": a.moving, "size_lwh": list(a.size),
                       "speed_mps": a.speed, "first_frame": int(fr[0]), "last_frame": int(fr[-1])}
                      for i, a, fr in instances],
    }
    atomic_write_json(drive / "gt/scene.json", scene)
    from gsmap.config import write_resolved
    write_resolved(cfg, drive / "gt", name="synth_config.json", preset=cfg.preset)
    for f in pending:
        f.result()
    pool.shutdown()
    workers.shutdown()
    if pbar is not None:
        pbar.close()

    # calibration of the day, then the drive folder into place
    atomic_write_text(out_dir / "calib_cam_to_cam.txt", C.calib_cam_to_cam_text(calib))
    atomic_write_text(out_dir / "calib_velo_to_cam.txt", C.calib_velo_to_cam_text(calib))
    atomic_write_text(out_dir / "calib_imu_to_velo.txt", C.calib_imu_to_velo_text(calib))
    final = out_dir / DRIVE_NAME
    if final.exists():
        shutil.rmtree(final)
    tmp.rename(final)
    return final


def _ordered(pool: ThreadPoolExecutor, fn, items, window: int):
    """fn over items on the pool, results in order, at most `window` in flight."""
    items = list(items)
    futs = [pool.submit(fn, x) for x in items[:window]]
    for k in range(len(items)):
        res = futs[k].result()
        futs[k] = None
        if k + window < len(items):
            futs.append(pool.submit(fn, items[k + window]))
        yield res


def frame_times(cfg: SynthConfig) -> np.ndarray:
    """[F] frame times (s): 10 Hz with the sub-millisecond jitter of a real trigger."""
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0xD817]))
    times = np.arange(cfg.frames) / cfg.fps + rng.uniform(-5e-4, 5e-4, cfg.frames)
    times[0] = 0.0
    return times


def generator_poses(cfg: SynthConfig) -> np.ndarray:
    """[F,4,4] T_world_cam (camera 2, world = camera 2 at frame 0) exactly as the
    generator places the cameras: what the written oxts and gt/poses.txt must give."""
    layout = make_layout(cfg)
    T_imu_cam = invert_T(C.kitti_calib(cfg.scale).T_cam2_imu)
    T_G_cam = np.array([layout.T_G_imu(t) for t in frame_times(cfg)]) @ T_imu_cam
    return invert_T(T_G_cam[0]) @ T_G_cam


def _drain(pending: list) -> list:
    # keep memory bounded: wait for old writes when too many are queued
    while len(pending) > 28:
        pending.pop(0).result()
    return pending


def _write_labels(path: Path, inst: np.ndarray) -> None:
    from gsmap.io.atomic import atomic_write_bytes
    atomic_write_bytes(path, (inst + 1).astype("<u2").tobytes())


def _gnss_origin(seed: int) -> tuple[float, float, float]:
    """A plausible origin around Karlsruhe, different for each seed."""
    r = np.random.default_rng(np.random.SeedSequence([seed, 0x6E55]))
    return 49.0 + float(r.uniform(0.0, 0.03)), 8.39 + float(r.uniform(0.0, 0.06)), 110.0 + float(r.uniform(0, 10))
