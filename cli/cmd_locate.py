"""`gsmap locate` and `gsmap eval`."""
from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from gsmap.errors import InputError
from gsmap_cli.common import emit_json, verbosity


def _floats(text: str | None, n: tuple[int, ...], what: str) -> np.ndarray | None:
    if text is None:
        return None
    try:
        vals = np.array([float(x) for x in text.split(",")])
    except ValueError:
        raise click.BadParameter(f"{what} must be comma-separated numbers, got '{text}'") from None
    if len(vals) not in n or not np.all(np.isfinite(vals)):
        raise click.BadParameter(f"{what} needs {' or '.join(map(str, n))} finite numbers, got '{text}'")
    return vals


def _intrinsics(text: str | None) -> np.ndarray | None:
    """fx,fy,cx,cy or a KITTI calib file (P2: / P_rect_02: / P0: line)."""
    if text is None:
        return None
    p = Path(text)
    if p.is_file():
        for line in p.read_text().splitlines():
            key, _, rest = line.partition(":")
            if key.strip() in ("P_rect_02", "P2", "P0", "P_rect_00"):
                vals = [float(x) for x in rest.split()]
                if len(vals) == 12:
                    return np.array(vals).reshape(3, 4)[:, :3]
        raise InputError("no P_rect_02/P2/P0 line with 12 numbers", p)
    fx, fy, cx, cy = _floats(text, (4,), "--intrinsics")
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def _config(preset: str, **overrides):
    from gsmap.config import resolve
    from gsmap.reloc.config import PRESETS

    return resolve(PRESETS, preset, **overrides)


@click.command("locate")
@click.argument("map_dir", type=click.Path(path_type=Path))
@click.argument("query", type=click.Path(path_type=Path), required=False)
@click.option("--preset", default="default", type=click.Choice(["default", "fast", "accurate"]))
@click.option("--features", default=None, help="Feature pipeline (extractor+matcher); default from the preset.")
@click.option("--fallback", default=None,
              help="Pipelines tried in turn when --features fails, e.g. xfeat+lighterglue (anchor features needed).")
@click.option("--topk", type=int, default=None, help="Anchors retrieved and verified.")
@click.option("--prior", default=None, help="Prior position x,y,z[,radius_m] in the map frame.")
@click.option("--prior-pose", type=click.Path(exists=True, path_type=Path), default=None,
              help="KITTI pose file; its first line's position is the prior (radius 10 m).")
@click.option("--intrinsics", default=None, help="fx,fy,cx,cy or a KITTI calib file; default: the map's K.")
@click.option("--max-iters", type=int, default=None, help="Render-and-refine iterations at most.")
@click.option("--tol-cm", type=float, default=None, help="Stop when the pose moves by at most this.")
@click.option("--weights", type=click.Path(path_type=Path), default=None,
              help="Folder with superpoint_v1.pth and superglue_outdoor.pth (for superpoint+superglue).")
@click.option("--sequence", type=click.Path(path_type=Path), default=None,
              help="Localize every image of this folder in order (tracking); writes KITTI and TUM trajectories.")
@click.option("-o", "--out", type=click.Path(path_type=Path), default=None,
              help="Also write the result JSON here (with --sequence: the output folder).")
@verbosity
def locate_cmd(map_dir, query, preset, features, fallback, topk, prior, prior_pose, intrinsics, max_iters, tol_cm,
               weights, sequence, out):
    """Localize one image against MAP: pose as JSON on stdout, exit 3 if not localized."""
    from gsmap.io.atomic import atomic_write_json
    from gsmap.reloc.locate import locate

    cfg = _config(preset, features=features, fallback=fallback, topk=topk, max_iters=max_iters, tol_cm=tol_cm,
                  weights=str(weights) if weights else None)
    K = _intrinsics(intrinsics)
    prior_v = _floats(prior, (3, 4), "--prior")
    prior_xyz = prior_v[:3] if prior_v is not None else None
    radius = float(prior_v[3]) if prior_v is not None and len(prior_v) == 4 else (50.0 if prior_v is not None else None)
    if prior_pose is not None:
        from gsmap.reloc.evaluate import read_kitti_poses

        prior_xyz, radius = read_kitti_poses(prior_pose)[0][:3, 3], 10.0
    if not (map_dir / "map.json").is_file():
        raise InputError("not a gsmap map (no map.json)", map_dir, "build one with `gsmap build`")
    if sequence is not None:
        from gsmap import progress
        from gsmap.reloc.sequence import locate_sequence

        files = locate_sequence(map_dir, sequence, out or sequence.parent / "trajectory", cfg, K=K,
                                progress=progress.bar)
        emit_json({k: str(v) for k, v in files.items()})
        return
    if query is None:
        raise click.UsageError("give a QUERY image or --sequence DIR")
    res = locate(map_dir, query, cfg, K=K, prior_xyz=prior_xyz, prior_radius=radius)
    if out is not None:
        atomic_write_json(out, res)
    emit_json(res)
    if res["status"] != "localized":
        raise click.exceptions.Exit(3)


@click.command("eval")
@click.argument("map_dir", type=click.Path(path_type=Path))
@click.argument("queries", type=click.Path(path_type=Path))
@click.option("--features", default=None, help="Comma-separated pipelines to compare, e.g. sift+nn,aliked+lightglue.")
@click.option("--preset", default="default", type=click.Choice(["default", "fast", "accurate"]))
@click.option("--fallback", default=None, help="Pipelines tried in turn when a query fails (see `locate`).")
@click.option("--method", default="gsmap", type=click.Choice(["gsmap", "single-shot", "sfm"]),
              help="gsmap: full render-and-refine; single-shot: stop after the first PnP; "
                   "sfm: hloc-style baseline against a triangulated model (--points).")
@click.option("--points", "points_dir", type=click.Path(path_type=Path), default=None,
              help="Triangulated model for --method sfm (from `gsmap triangulate`) [MAP, or MAP/points].")
@click.option("--limit", type=int, default=None, help="Only the first N queries.")
@click.option("-o", "--out", type=click.Path(path_type=Path), default=None, help="Output folder (default MAP/eval).")
@click.option("--weights", type=click.Path(path_type=Path), default=None)
@verbosity
def eval_cmd(map_dir, queries, features, preset, fallback, method, points_dir, limit, out, weights):
    """Localize a folder of queries with ground truth (poses.txt); metrics, report and plots."""
    from gsmap import progress
    from gsmap.reloc.evaluate import evaluate, format_table

    base = _config(preset, fallback=fallback, weights=str(weights) if weights else None)
    names = [s.strip() for s in features.split(",")] if features else [base.features]
    configs = {n: base.replace(features=n) for n in names}
    metrics = evaluate(map_dir, queries, out or map_dir / "eval", configs=configs, method=method, limit=limit,
                       progress=progress.bar, points_dir=points_dir)
    click.echo(format_table(metrics))


COMMANDS = [locate_cmd, eval_cmd]
