"""`gsmap triangulate`: a sparse point map from images + known poses (no LiDAR needed)."""
from __future__ import annotations

from pathlib import Path

import click

from gsmap.sfm.config import PRESETS, TriangulateConfig
from gsmap_cli.common import emit_json, verbosity

_D = TriangulateConfig()


@click.command("triangulate")
@click.argument("drive", type=click.Path(path_type=Path))
@click.option("-o", "--out", "out_dir", type=click.Path(path_type=Path), required=True,
              help="Points folder to write (sparse/, points.ply, features/, pairs.txt).")
@click.option("--preset", default="default", type=click.Choice(list(PRESETS)), show_default=True)
@click.option("--features", default=None, help=f"Feature pipeline (extractor+matcher) [{_D.features}].")
@click.option("--max-keypoints", type=int, default=None, help=f"Keypoints per image [{_D.max_keypoints}].")
@click.option("--max-pair-dist", type=float, default=None, help=f"Pair cameras at most this far apart, m [{_D.max_pair_dist:g}].")
@click.option("--max-pair-angle", type=float, default=None,
              help=f"Pair cameras whose optical axes differ by at most this, deg [{_D.max_pair_angle:g}].")
@click.option("--pairs-per-image", type=int, default=None, help=f"Nearest partners per image [{_D.pairs_per_image}].")
@click.option("--step", type=int, default=None, help=f"Use every N-th frame [{_D.step}].")
@click.option("--frames", default=None, metavar="START:STOP[:STEP]", help="Keep a slice of the drive's frames.")
@click.option("--poses", type=click.Path(path_type=Path), default=None,
              help="External trajectory of rectified camera 0 (KITTI or TUM), replacing the drive's.")
@click.option("--camera", default="image_02", show_default=True, help="Camera folder.")
@click.option("--seq", default=None, help="Sequence (tracking/odometry root) or drive number (raw day).")
@click.option("--max-reproj", type=float, default=None, help=f"Max reprojection error, px [{_D.max_reproj_px:g}].")
@click.option("--min-tri-angle", type=float, default=None, help=f"Min triangulation angle, deg [{_D.min_tri_angle_deg:g}].")
@click.option("--no-masks", is_flag=True, help="Keep keypoints on sky / dynamic masks.")
@click.option("--text", is_flag=True, help="Write the COLMAP model as text instead of binary.")
@click.option("--weights", type=click.Path(path_type=Path), default=None, help="Weights folder (superpoint+superglue).")
@click.option("--overwrite", is_flag=True, help="Replace an existing model in OUT.")
@verbosity
def triangulate_cmd(drive, out_dir, preset, features, max_keypoints, max_pair_dist, max_pair_angle, pairs_per_image,
                    step, frames, poses, camera, seq, max_reproj, min_tri_angle, no_masks, text, weights, overwrite):
    """Triangulate DRIVE's mapping frames with their known poses into a pycolmap model + coloured PLY."""
    import json

    from gsmap import progress
    from gsmap.config import resolve
    from gsmap.kitti import read_drive
    from gsmap.sfm import triangulate_drive
    from gsmap_cli.cmd_drive import parse_frames

    cfg = resolve(PRESETS, preset, features=features, max_keypoints=max_keypoints, max_pair_dist=max_pair_dist,
                  max_pair_angle=max_pair_angle, pairs_per_image=pairs_per_image, step=step,
                  max_reproj_px=max_reproj, min_tri_angle_deg=min_tri_angle, use_masks=False if no_masks else None,
                  binary=False if text else None, weights=str(weights) if weights else None)
    d = read_drive(drive, poses=poses, camera=camera, seq=seq, frames=parse_frames(frames))
    out = triangulate_drive(d, out_dir, cfg, overwrite=overwrite, progress=progress.bar)
    stats = json.loads((out / "stats.json").read_text())
    emit_json({"points_dir": str(out), "sparse": str(out / "sparse"), "ply": str(out / "points.ply"),
               **{k: stats[k] for k in ("images", "pairs", "points", "observations", "mean_track_length",
                                        "mean_reproj_px")}})


COMMANDS = [triangulate_cmd]
