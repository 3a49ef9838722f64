"""`gsmap export usd|ply` and `gsmap import ply`."""
from __future__ import annotations

from pathlib import Path

import click

from gsmap_cli.common import verbosity


def _frames(_ctx, _param, text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    a, sep, b = text.partition(":")
    try:
        lo, hi = int(a), int(b)
    except ValueError:
        raise click.BadParameter(f"expected A:B with integers (half-open, like a Python slice), got '{text}'") from None
    if not sep or lo < 0 or hi <= lo:
        raise click.BadParameter(f"expected A:B with 0 <= A < B, got '{text}'")
    return lo, hi


@click.group("export")
def export() -> None:
    """Write a map in a format other tools read (OpenUSD, standard 3DGS PLY)."""


@export.command("usd")
@click.argument("map_dir", type=click.Path(path_type=Path))
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--frames", default=None, callback=_frames, help="Frame range A:B (half-open) for the time samples; default: the whole drive.")
@click.option("--half", is_flag=True, help="Store the splat attributes as half floats (about half the size).")
@click.option("--points", is_flag=True, help="Also write a coloured UsdGeom.Points preview.")
@verbosity
def export_usd_cmd(map_dir: Path, out: Path, frames: tuple[int, int] | None, half: bool, points: bool) -> None:
    """MAP -> OUT.usda|.usdc|.usdz: Gaussian splat prims (UsdVol.ParticleField3DGaussianSplat),
    rigid objects with time-sampled transforms, the sky as a DomeLight, anchors as cameras."""
    import logging

    from gsmap.io.usd import export_usd

    path = export_usd(map_dir, out, frames=frames, half=half, points=points)
    logging.getLogger("gsmap").info("wrote %s", path)
    click.echo(str(path))


@export.command("ply")
@click.argument("map_dir", type=click.Path(path_type=Path))
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--frame", type=click.IntRange(min=0), default=None,
              help="Bake the dynamic nodes at this frame into the cloud.")
@click.option("--static", is_flag=True, help="Background only, even with --frame (the default without --frame).")
@verbosity
def export_ply_cmd(map_dir: Path, out: Path, frame: int | None, static: bool) -> None:
    """MAP -> OUT.ply in the standard 3DGS layout (splat viewers and trainers read it)."""
    from gsmap.io.ply import export_ply

    path = export_ply(map_dir, out, frame=frame, static=static or frame is None)
    click.echo(str(path))


@click.group("import")
def import_() -> None:
    """Bring splat clouds trained elsewhere into a gsmap map."""


@import_.command("ply")
@click.argument("ply", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Map folder to create.")
@click.option("--like", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Copy camera, world origin and trajectory from this map (so anchors can be baked).")
@verbosity
def import_ply_cmd(ply: Path, out: Path, like: Path | None) -> None:
    """IN.ply (standard 3DGS layout) -> a background-only map."""
    from gsmap.io.ply import import_ply

    path = import_ply(ply, out, like=like)
    click.echo(str(path))


COMMANDS = [export, import_]
