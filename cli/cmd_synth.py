"""`gsmap synth`: a procedural KITTI raw drive with ground truth and queries."""
from __future__ import annotations

from pathlib import Path

import click

from gsmap_cli.common import verbosity


@click.command("synth")
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--preset", type=click.Choice(["town", "boulevard", "highway"]), default="town",
              help="Scene: town road (buildings, some traffic), boulevard (trees), highway (open, dense traffic).")
@click.option("--frames", type=int, default=60, help="Frames at 10 Hz (about 1 m apart).")
@click.option("--scale", type=float, default=0.5, help="Image scale (1 = KITTI's 1242x375); LiDAR azimuth steps scale too.")
@click.option("--seed", type=int, default=0, help="Random seed: another seed gives another street (out-of-map queries).")
@click.option("--queries", type=int, default=None, help="Query images (default: frames // 3).")
@click.option("--supersample", type=int, default=None, help="Rays per pixel side for anti-aliasing (default 2).")
@click.option("--no-shadows", is_flag=True, help="Skip sun shadows (faster).")
@click.option("--full-aa", is_flag=True, help="Supersample every pixel, not only edges (slower, same picture to ~40 dB).")
@click.option("--threads", type=int, default=None, help="Frames rendered at once (default 2).")
@click.option("--overwrite", is_flag=True, help="Replace the contents of a non-empty OUT.")
@verbosity
def synth(out, preset, frames, scale, seed, queries, supersample, no_shadows, full_aa, threads, overwrite):
    """Write a synthetic KITTI raw day folder OUT (calib_*.txt and
    OUT/2011_09_26_drive_0001_sync/ with images, Velodyne scans, oxts,
    tracklets, sky and dynamic masks, gt/ and queries/)."""
    from gsmap.config import resolve
    from gsmap.synth import PRESETS, synthesize

    cfg = resolve(PRESETS, preset, frames=frames, scale=scale, seed=seed, queries=queries,
                  supersample=supersample, threads=threads, shadows=False if no_shadows else None,
                  adaptive_aa=False if full_aa else None)
    drive = synthesize(out, cfg, overwrite=overwrite)
    click.echo(str(drive))


COMMANDS = [synth]
