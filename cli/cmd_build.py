"""`gsmap build` and `gsmap render`."""
from __future__ import annotations

from pathlib import Path

import click

from gsmap.train.config import PRESETS, BuildConfig
from gsmap_cli.common import verbosity

_D = BuildConfig()


@click.command("build")
@click.argument("drive", type=click.Path(path_type=Path))
@click.option("-o", "--out", "map_dir", type=click.Path(path_type=Path), required=True, help="Map folder to write.")
@click.option("--preset", default="fast", type=click.Choice(list(PRESETS)), help="Named settings; options below override them.")
@click.option("--frames", default=None, help="Frames A:B of the drive (B exclusive) [all].")
@click.option("--stride", type=int, default=None, help=f"Use every N-th frame [{_D.stride}].")
@click.option("--holdout", type=int, default=None, help=f"Hold out every N-th frame for evaluation, 0 = none [{_D.holdout}].")
@click.option("--scale", type=float, default=None,
              help="Image scale of training [auto: 1 up to 700 px wide, else 0.5 (KITTI -> 621x188)].")
@click.option("--iters", type=int, default=None, help="Training iterations [preset's].")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default=None, help="cuda uses the gsplat backend [cpu].")
@click.option("--init", type=click.Choice(["auto", "lidar", "triangulated", "ply"]), default=None,
              help="Background initialisation: auto = LiDAR if the drive has it [auto].")
@click.option("--init-points", type=click.Path(path_type=Path), default=None,
              help="Point cloud (PLY) for --init triangulated/ply, e.g. from `gsmap triangulate`.")
@click.option("--no-dense-stereo", is_flag=True,
              help="Without LiDAR: skip the plane-sweep stereo points (init and depth prior from the triangulated "
                   "and road points only).")
@click.option("--no-rigid", is_flag=True, help="Keep moving vehicles in the background (no rigid nodes).")
@click.option("--no-deformable", is_flag=True, help="No deformable nodes for pedestrians and cyclists.")
@click.option("--smpl-model", type=click.Path(path_type=Path), default=None, help="SMPL-format body model .npz.")
@click.option("--smpl-params", type=click.Path(path_type=Path), default=None,
              help="Folder of <instance_id>.npz body parameters (with --smpl-model).")
@click.option("--seed", type=int, default=None, help=f"Random seed [{_D.seed}].")
@click.option("--checkpoint-every", type=int, default=None,
              help=f"Write a resumable checkpoint every N iterations, 0 = never [preset's: {_D.checkpoint_every}].")
@click.option("--resume", is_flag=True, help="Continue an interrupted build from its last checkpoint.")
@click.option("--overwrite", is_flag=True, help="Rebuild a folder that already holds a map.")
@verbosity
def build_cmd(drive, map_dir, preset, frames, stride, holdout, scale, iters, device, init, init_points, no_dense_stereo,
              no_rigid, no_deformable, smpl_model, smpl_params, seed, checkpoint_every, resume, overwrite):
    """Train a Gaussian scene-graph map of a KITTI drive (LiDAR + poses + masks)."""
    from gsmap.config import resolve
    from gsmap.train import build_map
    from gsmap_cli.common import emit_json

    if smpl_params and not smpl_model:
        raise click.BadParameter("--smpl-params needs --smpl-model")
    cfg = resolve(PRESETS, preset, frames=frames, stride=stride, holdout=holdout, scale=scale, iters=iters,
                  device=device, init=init, init_points=str(init_points) if init_points else None,
                  n_dense=0 if no_dense_stereo else None, rigid_nodes=False if no_rigid else None, deformable_nodes=False if no_deformable else None,
                  smpl_model=str(smpl_model) if smpl_model else None, smpl_params=str(smpl_params) if smpl_params else None,
                  seed=seed, checkpoint_every=checkpoint_every)
    out = build_map(drive, map_dir, cfg, resume=resume, overwrite=overwrite, preset=preset)
    import json

    m = json.loads((Path(out) / "metrics.json").read_text())
    emit_json({"map": str(out), **{k: m.get(k) for k in ("psnr", "ssim", "psnr_nonsky", "psnr_dynamic",
                                                          "depth_lidar_median_rel", "depth_gt_median_rel",
                                                          "gaussians", "build_seconds")}})


@click.command("render")
@click.argument("map_dir", type=click.Path(path_type=Path))
@click.option("--frame", type=int, default=None, help="Drive frame index to render from (its pose and time).")
@click.option("--pose", type=click.Path(path_type=Path), default=None, help="File with a T_world_cam (4x4 or 3x4).")
@click.option("--time", "time_", type=float, default=None, help="Time as a (fractional) frame index for dynamic nodes.")
@click.option("--static", is_flag=True, help="Background and sky only.")
@click.option("--path", "path_n", type=int, default=None, help="Render N views along the trajectory into OUT/ (a folder).")
@click.option("--scale", type=float, default=None, help="Image scale [the map's training scale].")
@click.option("--backend", type=click.Choice(["auto", "cpu", "cuda"]), default="auto")
@click.option("-o", "--out", type=click.Path(path_type=Path), required=True,
              help="Output .png (depth/alpha written beside it), or a folder with --path.")
@verbosity
def render_cmd(map_dir, frame, pose, time_, static, path_n, scale, backend, out):
    """Render RGB, depth (EXR + colourised PNG) and alpha of a map from a frame or a pose."""
    from gsmap.scene.views import render_views

    for p in render_views(map_dir, out, frame=frame, pose=pose, time=time_, static=static, path=path_n, scale=scale,
                          backend=backend):
        click.echo(str(p))


COMMANDS = [build_cmd, render_cmd]
