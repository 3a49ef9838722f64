"""`gsmap info` (a map or a drive) and `gsmap masks` (dynamic masks from tracklets)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from gsmap_cli.common import emit_json, verbosity


def _drive_options(f):
    f = click.option("--poses", type=click.Path(path_type=Path), default=None,
                     help="External trajectory of rectified camera 0 (KITTI 12 numbers a line, or TUM); "
                          "replaces oxts / poses.txt.")(f)
    f = click.option("--poses-format", type=click.Choice(["auto", "kitti", "tum"]), default="auto",
                     help="Format of --poses.")(f)
    f = click.option("--camera", default="image_02", help="Camera folder: image_02, image_03, image_00, image_01.")(f)
    f = click.option("--seq", default=None, help="Sequence (tracking/odometry root) or drive number (raw day).")(f)
    f = click.option("--frames", "frames", default=None, metavar="START:STOP[:STEP]",
                     help="Keep a slice of the frames (Python slice of frame positions, e.g. 10:50).")(f)
    return f


def parse_frames(text: str | None) -> slice | None:
    """'10:50', ':20', '5:', '0:100:2' -> slice; a bad spec is a usage error (exit 2)."""
    if text is None:
        return None
    parts = text.split(":")
    if len(parts) not in (2, 3):
        raise click.BadParameter(f"expected START:STOP[:STEP], got {text!r}", param_hint="--frames")
    try:
        vals = [int(p) if p.strip() else None for p in parts]
    except ValueError:
        raise click.BadParameter(f"expected integers in START:STOP[:STEP], got {text!r}",
                                 param_hint="--frames") from None
    if len(vals) == 3 and vals[2] is not None and vals[2] <= 0:
        raise click.BadParameter("STEP must be positive", param_hint="--frames")
    return slice(*vals)


def _read(path: Path, poses: Path | None, poses_format: str, camera: str, seq: str | None, frames: str | None):
    from gsmap.kitti import read_drive

    return read_drive(path, poses=poses, poses_format=poses_format, camera=camera, seq=seq,
                      frames=parse_frames(frames))


def _format_tree(obj: Any, indent: int = 0) -> list[str]:
    pad = "  " * indent
    lines: list[str] = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            if isinstance(v, (dict, list)) and v and not all(isinstance(x, (int, float, str)) for x in
                                                            (v if isinstance(v, list) else [None])):
                lines.append(f"{pad}{k}:")
                lines += _format_tree(v, indent + 1)
            else:
                lines.append(f"{pad}{k}: {v}")
    elif isinstance(obj, list):
        for v in obj:
            if isinstance(v, dict):
                lines.append(f"{pad}- " + ", ".join(f"{k}={x}" for k, x in v.items()))
            else:
                lines.append(f"{pad}- {v}")
    else:
        lines.append(f"{pad}{obj}")
    return lines


@click.command("info")
@click.argument("path", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@_drive_options
@verbosity
def info(path: Path, as_json: bool, poses: Path | None, poses_format: str, camera: str, seq: str | None,
         frames: str | None) -> None:
    """What a map (a folder with map.json) or a KITTI drive holds: frames, time span, path
    length, image size, sensors present, instances per class."""
    if (path / "map.json").is_file():
        from gsmap.io.map_store import summarize_map

        s = summarize_map(path)
        if as_json:
            emit_json(s)
        else:
            click.echo("\n".join(_format_tree(s)))
        return
    from gsmap.kitti.summary import format_summary, summarize_drive

    s = summarize_drive(_read(path, poses, poses_format, camera, seq, frames))
    if as_json:
        emit_json(s)
    else:
        click.echo(format_summary(s))


@click.command("masks")
@click.argument("drive", type=click.Path(path_type=Path))
@click.option("--dilate-px", type=click.IntRange(0, 100), default=4, help="Grow each mask by this many pixels.")
@_drive_options
@verbosity
def masks(drive: Path, dilate_px: int, poses: Path | None, poses_format: str, camera: str, seq: str | None,
          frames: str | None) -> None:
    """Write dynamic masks (uint8 PNG, 255 = dynamic) from the drive's tracklets: each 3D box
    projected, clipped at the camera, filled as a convex hull, next to the images in
    dynamic_mask_0X/."""
    from gsmap.kitti.masks import write_dynamic_masks

    from gsmap.errors import InputError

    d = _read(drive, poses, poses_format, camera, seq, frames)
    if not d.instances:
        raise InputError("no tracklets in the selected frames (tracklet_labels.xml or label_02): "
                         "nothing to mask", d.root)
    paths = write_dynamic_masks(d, dilate_px=dilate_px)
    folder = paths[0].parent if paths else None
    click.echo(f"wrote {len(paths)} dynamic masks ({len(d.instances)} instances) to {folder}")


COMMANDS = [info, masks]
