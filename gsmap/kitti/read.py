"""`read_drive`: detect the KITTI layout of a path and read it into one `Drive`.

Accepted paths:
- raw: a drive folder `<date>_drive_XXXX_sync/` (calib files in its parent), or a
  day folder holding exactly one `*_sync` drive (`seq="0001"` picks
  `*_drive_0001_sync` among several);
- tracking: `<root>/image_02/<seq>` (the sequence folder of the images), or the
  root (holding image_02/, calib/, oxts/; a `training/` split inside is entered)
  with `seq="0001"` (or `"1"`); a root with a single sequence needs no seq;
- odometry: `<root>/sequences/<seq>` (poses at `<root>/poses/<seq>.txt`), or the
  root with `seq=`.
"""
from __future__ import annotations

import logging
import os
import re
from pathlib import Path

from gsmap.errors import InputError
from gsmap.kitti.drive import Drive

log = logging.getLogger(__name__)

_CAM_DIR = re.compile(r"image_0[0-3]", re.ASCII)
LAYOUT_HELP = ("expected a KITTI raw drive (<date>_drive_XXXX_sync/ with image_02/data) or day folder, "
               "a tracking root (image_02/, calib/, oxts/) or sequence folder image_02/<seq>, "
               "or an odometry sequence folder sequences/<seq> with calib.txt")


def _pick(names: list[str], seq: str | None, what: str, where: Path) -> str:
    if seq is not None:
        seq = str(seq)
        for cand in (seq, seq.zfill(4), seq.zfill(2)):
            if cand in names:
                return cand
        raise InputError(f"{what} {seq!r} not found (have: {', '.join(names[:10]) or 'none'})", where)
    if len(names) == 1:
        return names[0]
    if not names:
        raise InputError(f"no {what} in folder", where, LAYOUT_HELP)
    raise InputError(f"holds {len(names)} {what}s ({', '.join(names[:6])}{', ...' if len(names) > 6 else ''}): "
                     "choose one", where, "pass the folder of one, or --seq")


def _is_raw_drive(p: Path) -> bool:
    if any((p / f"image_0{c}" / "data").is_dir() for c in range(4)):
        return True
    return p.name.endswith("_sync") and (p.parent / "calib_cam_to_cam.txt").is_file()


def _is_tracking_root(p: Path) -> bool:
    return (p / "calib").is_dir() and any((p / f"image_0{c}").is_dir() for c in range(4))


def _is_odometry_seq(p: Path) -> bool:
    return (p / "calib.txt").is_file() and any((p / f"image_{c}").is_dir() for c in range(4))


def detect_layout(path: str | Path, seq: str | None = None) -> tuple[str, Path, str | None]:
    """(layout, folder, sequence) for a path: ('raw', drive_dir, None), ('tracking', root, seq)
    or ('odometry', seq_dir, seq)."""
    try:
        return _detect_layout(path, seq)
    except OSError as e:  # unreadable folders (permissions, I/O errors)
        raise InputError(f"cannot read folder: {e.strerror}", e.filename or path) from None


def _detect_layout(path: str | Path, seq: str | None) -> tuple[str, Path, str | None]:
    p = Path(path)
    if not p.exists():
        raise InputError("no such file or folder", p)
    if not p.is_dir():
        raise InputError("not a folder", p, LAYOUT_HELP)
    p = Path(os.path.abspath(p))
    if _CAM_DIR.fullmatch(p.parent.name) and _is_tracking_root(p.parent.parent):
        return "tracking", p.parent.parent, p.name
    if _is_raw_drive(p):
        return "raw", p, None
    if (p / "calib_cam_to_cam.txt").is_file():
        drives = sorted(d.name for d in p.iterdir() if d.is_dir() and d.name.endswith("_sync"))
        if seq is not None:
            hit = [d for d in drives if d == seq or d.endswith(f"_drive_{str(seq).zfill(4)}_sync")]
            if not hit:
                raise InputError(f"drive {seq!r} not found (have: {', '.join(drives) or 'none'})", p)
            drives = hit
        return "raw", p / _pick(drives, None, "*_sync drive", p), None
    if _is_odometry_seq(p):
        return "odometry", p, p.name
    if (p / "sequences").is_dir():
        names = sorted(d.name for d in (p / "sequences").iterdir() if d.is_dir())
        s = _pick(names, seq, "sequence", p / "sequences")
        return "odometry", p / "sequences" / s, s
    if not _is_tracking_root(p) and _is_tracking_root(p / "training"):
        log.info("using the training split of %s", p)
        p = p / "training"
    if _is_tracking_root(p):
        cam_dir = next(p / f"image_0{c}" for c in (2, 3, 0, 1) if (p / f"image_0{c}").is_dir())
        names = sorted(d.name for d in cam_dir.iterdir() if d.is_dir())
        return "tracking", p, _pick(names, seq, "sequence", cam_dir)
    if not any(p.iterdir()):
        raise InputError("empty folder", p, LAYOUT_HELP)
    raise InputError("cannot tell the KITTI layout of this folder", p, LAYOUT_HELP)


def read_drive(path: str | Path, *, poses: Path | str | None = None, poses_format: str = "auto",
               camera: str = "image_02", frames: slice | None = None, seq: str | None = None) -> Drive:
    """Read a KITTI raw, tracking or odometry drive (layout detected from `path`).

    Args:
        path: see the module docstring for the accepted folders.
        poses: an external trajectory of rectified camera 0 (KITTI odometry: 12 numbers a
            line, T_world_cam0; or TUM: t tx ty tz qx qy qz qw), one pose per frame; it
            replaces oxts / poses.txt.
        poses_format: "auto" (12 columns -> kitti, 8 -> tum), "kitti" or "tum".
        camera: image_02 (default), image_03, image_00, image_01; for odometry image_0X is
            sequences/<seq>/image_X and the default falls back to image_0 if image_2 is absent.
        frames: a slice of the frames to keep (the world origin is the first kept camera).
        seq: the sequence (tracking, odometry) or drive number (raw day folder).

    Returns: the Drive; world = the camera at the first kept frame (design §3).
    Raises: InputError (one line naming file and problem) on anything malformed.
    """
    layout, folder, s = detect_layout(path, seq)
    p = Path(path)
    if layout == "tracking" and camera == "image_02" and _CAM_DIR.fullmatch(p.parent.name):
        camera = p.parent.name            # root/image_03/<seq> means camera 3
    kw = dict(poses=Path(poses) if poses is not None else None, poses_format=poses_format, camera=camera,
              frames=frames)
    if layout == "raw":
        from gsmap.kitti.raw import read_raw
        return read_raw(folder, **kw)
    if layout == "tracking":
        from gsmap.kitti.tracking import read_tracking
        return read_tracking(folder, s, **kw)
    from gsmap.kitti.odometry import read_odometry
    return read_odometry(folder, **kw)
