"""`gsmap build`: a drive -> a trained scene graph in the map store (design §6).

Steps: lock MAP, split frames (held-out every N-th), open the frames (images /
masks / LiDAR depth decoded on demand, at most cfg.frame_cache kept), initialise
the graph (or resume from the last checkpoint), optimise Eq. 5 with per-parameter
Adam, coarse-to-fine resolution, progressive SH and per-node densification,
evaluate on held-out frames, write the map, previews, metrics.json and the
resolved config.

Determinism (so --resume ends where an uninterrupted build would): the frame
order of every epoch and the random draws of every densification round are
seeded by (seed, epoch) and (seed, step), not by a running RNG.
"""
from __future__ import annotations

import json
import logging
import math
import os
import shutil
import time
from pathlib import Path

import numpy as np
import torch

from gsmap.errors import GsmapError, InputError
from gsmap.io.atomic import atomic_write_json
from gsmap.scene.init_points import InitSettings
from gsmap.train.config import BuildConfig
from gsmap.train.densify import DensifyStats, densify_and_prune, reset_opacity
from gsmap.train.losses import anisotropy_loss, total_loss
from gsmap.train.optim import NamedAdam, exp_decay

log = logging.getLogger("gsmap.train")

# Config keys that may change between a build and its --resume.
RESUMABLE_KEYS = {"eval_every", "checkpoint_every", "previews", "device", "frame_cache"}


class TrainingDiverged(GsmapError):
    """The loss became NaN or exploded; the last good checkpoint is kept."""

    exit_code = 1


def scene_extent(T_world_cams: list[np.ndarray]) -> float:
    """3DGS's radius of the camera centres (x1.1), at least 20 m: a driving scene
    reaches far beyond a short or slow trajectory."""
    c = np.array([T[:3, 3] for T in T_world_cams])
    r = float(np.linalg.norm(c - c.mean(0), axis=1).max()) * 1.1 if len(c) else 0.0
    return max(r, 20.0)


def downscale_at(cfg: BuildConfig, step: int) -> int:
    d = int(cfg.res_schedule[0][1])
    for frac, ds in cfg.res_schedule:
        if step >= frac * cfg.iters:
            d = int(ds)
    return d


def make_optimizer(graph, cfg: BuildConfig, extent: float) -> NamedAdam:
    params, lrs = {}, {}
    base = {"means": cfg.lr_means * extent, "quats": cfg.lr_quats, "log_scales": cfg.lr_scales,
            "opacity_logits": cfg.lr_opacity, "sh0": cfg.lr_sh0, "shN": cfg.lr_shN}
    for node in graph.gaussian_nodes():
        for k, v in node.gaussians.params.items():
            params[f"{node.name}.{k}"] = v
            # Object nodes: their frame is metres too, but their extent is the box.
            lrs[f"{node.name}.{k}"] = base[k] if k != "means" or node.kind == "background" else cfg.lr_means * max(node.extent, 1.0) * 4
        for k, v in node.extra_params().items():
            params[f"{node.name}.{k}"] = v
            lrs[f"{node.name}.{k}"] = cfg.lr_pose if k == "pose_delta" else (cfg.lr_pose * 2 if k == "body_pose" else cfg.lr_mlp)
    if graph.sky is not None:
        params["sky.cubemap"] = graph.sky.cubemap
        lrs["sky.cubemap"] = cfg.lr_sky
    return NamedAdam(params, lrs)


def _means_lr(node, cfg: BuildConfig, extent: float, step: int) -> float:
    scale = extent if node.kind == "background" else max(node.extent, 1.0) * 4
    return exp_decay(step, cfg.iters, cfg.lr_means * scale, cfg.lr_means_final * scale)


def _regularisers(graph, out, t: float, cfg: BuildConfig) -> torch.Tensor:
    reg = torch.zeros(())
    if cfg.lambda_aniso > 0 and out.log_scales is not None:
        reg = reg + cfg.lambda_aniso * anisotropy_loss(out.log_scales, cfg.aniso_max_ratio)
    for node, _, _, _ in out.slices:
        if node.kind in ("rigid", "smpl") and cfg.lambda_pose_smooth > 0:
            reg = reg + cfg.lambda_pose_smooth * node.regularisation(t)
        elif node.kind == "deformable":
            reg = reg + cfg.lambda_deform * node.regularisation(t)
    return reg


def _depth_prior(map_dir: Path, points: np.ndarray | None) -> np.ndarray | None:
    """The LiDAR-free depth prior points [N,3]: written beside the checkpoints when a
    build starts (points given), read back when it resumes (points None)."""
    from safetensors.numpy import load_file, save_file

    from gsmap.io.atomic import atomic_path
    from gsmap.train.checkpoint import CKPT_DIR

    path = Path(map_dir) / CKPT_DIR / "depth_prior.safetensors"
    if points is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            save_file({"xyz": np.ascontiguousarray(points, dtype=np.float64)}, str(tmp))
        return points
    return load_file(str(path))["xyz"] if path.is_file() else None


def _load_drive(drive_path):
    from gsmap.kitti import Drive, read_drive

    return drive_path if isinstance(drive_path, Drive) else read_drive(drive_path)


def _manifest(drive, drive_path: Path, cfg: BuildConfig, train_ids, held_ids, graph, metrics: dict) -> dict:
    from gsmap.io.map_store import new_manifest

    return new_manifest(
        source={"path": str(Path(drive_path).resolve()), "layout": drive.layout, "frames_used": list(map(int, train_ids)),
                "holdout": list(map(int, held_ids)), "frame_names": [drive.frames[i].name for i in train_ids]},
        camera={"K": np.asarray(drive.K, dtype=float).tolist(), "width": int(drive.width), "height": int(drive.height),
                "name": drive.camera},
        world_origin={"gnss": list(map(float, drive.gnss_origin)) if drive.gnss_origin is not None else None,
                      "frame": f"{drive.camera} of frame {drive.frames[0].name}"},
        init=getattr(graph, "init_source", "lidar"),
        config=cfg.to_dict(),
        metrics=metrics,
        trajectory=[np.asarray(drive.frames[i].T_world_cam, dtype=float).tolist() for i in train_ids],
        trajectory_frames=list(map(int, train_ids)),
    )


def _clean_metrics(x):
    if isinstance(x, float):
        return None if not math.isfinite(x) else x
    if isinstance(x, dict):
        return {k: _clean_metrics(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_clean_metrics(v) for v in x]
    return x


def build_map(drive_path, map_dir: Path, config: BuildConfig, *, resume: bool = False, overwrite: bool = False,
              preset: str | None = None) -> Path:
    """Train a map of the drive at `drive_path` (a folder any reader knows, or a
    `Drive`) into `map_dir`; returns `map_dir`. A folder that already holds a
    finished map is refused unless `overwrite` (rebuild) or `resume` (no-op
    completion of a finished build, continuation of an interrupted one)."""
    from gsmap.train.lock import map_lock

    from gsmap.train.threads import configure_threads

    configure_threads()
    map_dir = Path(map_dir)
    if (map_dir / "map.json").exists() and not (resume or overwrite):
        raise InputError("folder already holds a map", map_dir, "pass --overwrite to rebuild it or --resume to continue")
    drive = _load_drive(drive_path)      # bad input fails before MAP is created
    with map_lock(map_dir):
        _build(drive, map_dir, config, resume, preset)
    return map_dir


def _build(drive_path, map_dir: Path, cfg: BuildConfig, resume: bool, preset: str | None) -> Path:
    from gsmap.config import write_resolved
    from gsmap.io.map_store import save_map
    from gsmap.progress import bar
    from gsmap.scene.build_graph import GraphSettings, init_graph
    from gsmap.train import checkpoint as ck
    from gsmap.train.data import split_frames
    from gsmap.train.frame_store import frame_store, level1_images, level1_skies
    from gsmap.train.evaluate import evaluate
    from gsmap.train.image_metrics import psnr
    from gsmap.train.previews import write_previews

    t_start = time.time()
    if cfg.device not in ("cpu", "cuda"):
        raise InputError(f"--device must be cpu or cuda, got {cfg.device!r}")
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda but no CUDA GPU is available", hint="use --device cpu")
    backend = "cuda" if cfg.device == "cuda" else "cpu"
    if cfg.iters < 1:
        raise InputError("--iters must be >= 1")

    drive = _load_drive(drive_path)
    drive_path = drive.root
    train_ids, held_ids = split_frames(drive, cfg.frames, cfg.stride, cfg.holdout)
    eval_ids = held_ids if held_ids else train_ids[:: max(1, len(train_ids) // 5)][:5]
    downscales = sorted({int(d) for _, d in cfg.res_schedule} | {1})

    ckpt_path = ck.latest_checkpoint(map_dir) if resume else None
    if resume and ckpt_path is None and (map_dir / "map.json").is_file():
        # A finished build (its checkpoints are removed at the end): nothing to do,
        # unless the settings differ.
        old = json.loads((map_dir / "map.json").read_text()).get("config", {})
        diff = sorted(k for k, v in cfg.to_dict().items() if k not in RESUMABLE_KEYS and old.get(k) != v)
        if diff:
            raise InputError(f"cannot resume: the map was built with different settings ({', '.join(diff)})",
                             map_dir / "map.json", "resume with the same options, or build into a new folder")
        log.info("%s is already complete", map_dir)
        return map_dir / "map.json"
    if resume and ckpt_path is None:
        log.warning("no checkpoint in %s: starting from scratch", map_dir / ck.CKPT_DIR)
    doc = tens = None
    if ckpt_path is not None:
        doc, tens = ck.load_checkpoint(ckpt_path)
        old = doc.get("config", {})
        diff = sorted(k for k, v in cfg.to_dict().items() if k not in RESUMABLE_KEYS and old.get(k) != v)
        if diff:
            raise InputError(f"cannot resume: the checkpoint was made with different settings ({', '.join(diff)})",
                             ckpt_path, "resume with the same options, or build into a new folder")
    elif (map_dir / ck.CKPT_DIR).exists():
        shutil.rmtree(map_dir / ck.CKPT_DIR)

    log.info("%d training frames, %d held out; preparing data", len(train_ids), len(held_ids))
    from gsmap.train.config import train_scale

    scale = train_scale(cfg, drive.width)
    if not 0 < scale <= 4:
        raise InputError(f"--scale must be in (0, 4], got {scale:g}")
    frames = frame_store(drive, sorted(set(train_ids) | set(eval_ids)), scale, downscales, with_gt=True,
                         capacity=cfg.frame_cache)
    extent = scene_extent([drive.frames[i].T_world_cam for i in train_ids])

    if doc is not None:
        graph = ck.restore_graph(doc, tens)
        graph.init_source = doc.get("init_source", "lidar")
        start = int(doc["step"])
        history = doc.get("history", [])
        elapsed0 = float(doc.get("elapsed_s", 0.0))
    else:
        torch.manual_seed(cfg.seed)
        # Lazy too (the same arrays as frames[i].levels[1]): colouring the points goes
        # through every training frame, several times.
        images = level1_images(drive, train_ids, scale, cfg.frame_cache)
        sky = level1_skies(drive, train_ids, scale, cfg.frame_cache)
        # Initialisation works at the training resolution: scale K / size in a view of the drive.
        from dataclasses import replace as dc_replace

        L1 = frames[train_ids[0]].levels[1]
        drive_s = dc_replace(drive, K=L1.K.double().numpy(), width=L1.width, height=L1.height)
        gs = GraphSettings(init=cfg.init, init_points=cfg.init_points, rigid_nodes=cfg.rigid_nodes,
                           deformable_nodes=cfg.deformable_nodes, sky_resolution=cfg.sky_resolution,
                           sh_degree=cfg.sh_degree, smpl_model=cfg.smpl_model, smpl_params=cfg.smpl_params)
        ins = InitSettings(voxel=cfg.voxel, max_points=cfg.max_init_points, n_near=cfg.n_near, n_far=cfg.n_far,
                           n_dense=cfg.n_dense, n_ground=cfg.n_ground, seed=cfg.seed)
        graph = init_graph(drive_s, train_ids, gs, ins, images, sky or None, extent)
        del images, sky                  # their cached frames are not needed for training
        start, history, elapsed0 = 0, [], 0.0
    depth_points = _depth_prior(map_dir, getattr(graph, "depth_prior_points", None) if doc is None else None)
    if depth_points is not None:
        # No LiDAR: the measured points' depth supervises in its place (a resumed build
        # reads the same points back from the checkpoint folder).
        frames = frame_store(drive, sorted(set(train_ids) | set(eval_ids)), scale, downscales, with_gt=True,
                             capacity=cfg.frame_cache, depth_points=depth_points)

    opt = make_optimizer(graph, cfg, extent)
    stats = {n.name: DensifyStats(len(n.gaussians)) for n in graph.gaussian_nodes()}
    if doc is not None:
        ck.restore_optimizer(opt, doc, tens)
        for n in graph.gaussian_nodes():
            if f"dens/{n.name}/grad" in tens:
                stats[n.name].grad = tens[f"dens/{n.name}/grad"].clone()
                stats[n.name].count = tens[f"dens/{n.name}/count"].clone()
        ck.restore_rng(doc)
    densify_stop = int(cfg.densify_stop_frac * cfg.iters)
    last_ckpt = start if doc is not None else None
    ema = doc.get("loss_ema") if doc is not None else None

    def checkpoint(step: int) -> None:
        nonlocal last_ckpt
        ck.save_checkpoint(map_dir, step, graph, opt, stats,
                           {"config": cfg.to_dict(), "history": history, "loss_ema": ema,
                            "elapsed_s": elapsed0 + time.time() - t_start, "init_source": getattr(graph, "init_source", "lidar")})
        last_ckpt = step

    n_train = len(train_ids)
    pbar = bar(total=cfg.iters, initial=start, desc="build")
    t_loop = time.time()
    step = start
    try:
        for step in range(start, cfg.iters):
            epoch, k = divmod(step, n_train)
            fi = train_ids[int(np.random.default_rng([cfg.seed, epoch]).permutation(n_train)[k])]
            fd = frames[fi]
            L = fd.levels[downscale_at(cfg, step)]
            for node in graph.gaussian_nodes():
                opt.lrs[f"{node.name}.means"] = _means_lr(node, cfg, extent, step)
            sh_deg = min(step // max(cfg.sh_increase_every, 1), cfg.sh_degree)
            out = graph.render(fd.T_world_cam, L.K, L.width, L.height, t=float(fi), sh_degree=sh_deg, backend=backend)
            if out.means2d is not None and out.means2d.requires_grad:
                out.means2d.retain_grad()
            reg = _regularisers(graph, out, float(fi), cfg)
            lidar = L.lidar is not None
            loss, terms = total_loss(out.rgb, L.rgb, lambda_ssim=cfg.lambda_ssim, depth=out.depth,
                                     lidar=L.lidar if lidar else L.depth_prior,
                                     lambda_depth=cfg.lambda_depth if lidar else cfg.lambda_depth_prior,
                                     alpha=out.alpha, sky=L.sky, lambda_opacity=cfg.lambda_opacity, reg=reg)
            lv = float(loss.detach())
            if not math.isfinite(lv) or (ema is not None and step - start > 20 and lv > cfg.explode_factor * ema):
                where = (f"the last good checkpoint (step {last_ckpt}) is kept in {map_dir / ck.CKPT_DIR}"
                         if last_ckpt is not None else "no checkpoint had been written yet")
                raise TrainingDiverged(f"training diverged at step {step}: loss {lv:.4g}"
                                       f"{'' if ema is None else f' (running mean {ema:.4g})'}; {where}; "
                                       "lower the learning rates (e.g. lr_means) and build again or --resume")
            ema = lv if ema is None else 0.98 * ema + 0.02 * lv
            loss.backward()
            if out.means2d is not None and out.means2d.grad is not None and step < densify_stop:
                g2 = out.means2d.grad
                for node, s0, n, idx in out.slices:
                    stats[node.name].add(g2[s0:s0 + n], out.radii[s0:s0 + n], L.width, L.height, idx)
            rows = {f"{node.name}.{k}": idx for node, _, _, idx in out.slices if idx is not None
                    for k in node.gaussians.params}
            opt.step(rows)
            opt.zero_grad()
            step1 = step + 1
            if cfg.densify_start <= step1 < densify_stop and step1 % cfg.densify_every == 0:
                gen = torch.Generator().manual_seed(cfg.seed * 1_000_003 + step1)
                budget = cfg.max_gaussians - graph.num_gaussians()
                for node in graph.gaussian_nodes():
                    r = densify_and_prune(node, opt, stats[node.name], grad_threshold=cfg.grad_threshold,
                                          percent_dense=cfg.percent_dense, prune_opacity=cfg.prune_opacity,
                                          budget=max(budget, 0) if node.kind == "background" else max(budget, 0) // 4 + 200,
                                          generator=gen)
                    budget -= r["cloned"] + r["split"] - r["pruned"]
            if cfg.reset_every and step1 % cfg.reset_every == 0 and step1 < densify_stop:
                for node in graph.gaussian_nodes():
                    reset_opacity(node, opt)
            if step % 10 == 0:
                with torch.no_grad():
                    p = psnr(out.rgb.detach(), L.rgb)
                el = time.time() - t_loop
                rate = (step1 - start) / max(el, 1e-9)
                pbar.set_postfix(loss=f"{lv:.4f}", psnr=f"{p:.2f}", gaussians=graph.num_gaussians(),
                                 its=f"{rate:.2f}", refresh=False)
                if pbar.disable and step % 100 == 0:
                    log.info("step %d/%d: loss %.4f, PSNR %.2f dB, %d Gaussians, %.2f it/s", step1, cfg.iters, lv, p,
                             graph.num_gaussians(), rate)
            pbar.update(1)
            if cfg.eval_every and step1 % cfg.eval_every == 0 and step1 < cfg.iters:
                ev = evaluate(graph, frames, eval_ids, backend=backend)
                history.append({"step": step1, "psnr": ev["psnr"], "ssim": ev["ssim"], "gaussians": graph.num_gaussians()})
                log.info("step %d: held-out PSNR %.2f dB, SSIM %.3f", step1, ev["psnr"], ev["ssim"])
            if cfg.checkpoint_every and step1 % cfg.checkpoint_every == 0 and step1 < cfg.iters:
                checkpoint(step1)
    finally:
        pbar.close()

    train_s = elapsed0 + time.time() - t_start
    ev = evaluate(graph, frames, eval_ids, backend=backend)
    metrics = {k: v for k, v in ev.items() if k != "per_frame"}
    metrics.update({"eval_set": "holdout" if held_ids else "train", "steps": cfg.iters,
                    "gaussians": graph.num_gaussians(), "build_seconds": round(train_s, 2),
                    "nodes": {n.kind: sum(1 for m in graph.gaussian_nodes() if m.kind == n.kind)
                              for n in graph.gaussian_nodes()}})
    metrics = _clean_metrics(metrics)
    write_previews(graph, frames, eval_ids[:: max(1, len(eval_ids) // max(cfg.previews, 1))][: cfg.previews],
                   map_dir / "previews", backend=backend)
    manifest = _manifest(drive, drive_path, cfg, train_ids, held_ids, graph, metrics)
    manifest["camera"]["train_scale"] = scale
    metrics["train_resolution"] = [frames[eval_ids[0]].levels[1].width, frames[eval_ids[0]].levels[1].height]
    path = save_map(map_dir, manifest, graph.to_node_data())
    atomic_write_json(map_dir / "metrics.json", _clean_metrics({**metrics, "per_frame": ev["per_frame"], "history": history,
                                                                  "total_seconds": round(time.time() - t_start + elapsed0, 2)}))
    write_resolved(cfg, map_dir, preset=preset)
    # A finished map needs no checkpoints (they hold optimizer moments: ~3x the map).
    shutil.rmtree(map_dir / ck.CKPT_DIR, ignore_errors=True)
    log.info("map written to %s: held-out PSNR %s dB, %d Gaussians", map_dir, metrics.get("psnr"), graph.num_gaussians())
    return path
