"""Frame files of a drive: numbered images and scans, gap checks, mask folders,
and the assembly of `Frame`s shared by all readers."""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsmap.errors import InputError
from gsmap.geometry import invert_T
from gsmap.kitti.drive import Frame
from gsmap.kitti.text import check_finite_poses

_NUMBERED = re.compile(r"\d{1,12}", re.ASCII)
_IMAGE_DIR = re.compile(r"image_0?[0-3]", re.ASCII)


@dataclass(frozen=True)
class NumberedFile:
    number: int
    name: str          # stem, e.g. "0000000012"
    path: Path


def numbered_files(folder: Path, ext: str, what: str, *, required: bool = True) -> list[NumberedFile]:
    """Files `<digits>.<ext>` of a folder in numeric order; refuses gaps and empty folders."""
    folder = Path(folder)
    if not folder.is_dir():
        if required:
            raise InputError(f"{what} folder not found", folder)
        return []
    try:
        entries = list(folder.iterdir())
    except OSError as e:
        raise InputError(f"cannot list {what} folder: {e.strerror}", folder) from None
    files = []
    for p in entries:
        if p.suffix.lower() == f".{ext}" and _NUMBERED.fullmatch(p.stem) and not p.name.startswith("."):
            files.append(NumberedFile(int(p.stem), p.stem, p))
    files.sort(key=lambda f: f.number)
    if not files:
        raise InputError(f"no {what} (*.{ext}) in folder (empty)", folder)
    for a, b in zip(files, files[1:]):
        if b.number == a.number:
            raise InputError(f"two {what} files for frame {a.number}: {a.path.name}, {b.path.name}", folder)
        if b.number != a.number + 1:
            missing = str(a.number + 1).zfill(len(a.name))
            raise InputError(f"missing frame {missing}: numbering of {what} jumps from {a.name} to {b.name}",
                             folder)
    return files


def match_files(images: list[NumberedFile], others: list[NumberedFile], folder: Path, what: str) -> list[Path]:
    """The `others` file of every image frame (same number), or one clear error."""
    if len(others) != len(images):
        raise InputError(f"image and {what} counts differ: {len(images)} images, {len(others)} {what} files",
                         folder)
    by_num = {f.number: f.path for f in others}
    for im in images:
        if im.number not in by_num:
            raise InputError(f"no {what} file for frame {im.name}", folder)
    return [by_num[im.number] for im in images]


def check_scan_sizes(paths: list[Path]) -> None:
    """A .bin of 4 float32 per point: a size not a multiple of 16 is a truncated scan (cheap stat)."""
    for p in paths:
        try:
            n = p.stat().st_size
        except OSError as e:
            raise InputError(f"cannot read Velodyne scan: {e.strerror}", p) from None
        if n == 0:
            raise InputError("empty Velodyne scan (0 bytes)", p)
        if n % 16:
            raise InputError(f"truncated Velodyne scan: {n} bytes is not a multiple of 16 "
                             "(4 float32 per point)", p, "re-extract the scan")


def mask_dir(image_dir: Path, kind: str) -> Path:
    """image_02/data -> sky_mask_02/data (raw), image_02/0001 -> sky_mask_02/0001 (tracking),
    image_0 -> sky_mask_0 (odometry): the mask folder mirrors the image folder."""
    parts = list(Path(image_dir).parts)
    for i in range(len(parts) - 1, -1, -1):
        if _IMAGE_DIR.fullmatch(parts[i]):
            parts[i] = parts[i].replace("image_", f"{kind}_mask_", 1)
            return Path(*parts)
    raise ValueError(f"not an image folder: {image_dir}")


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the image header (no decode)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return int(im.size[0]), int(im.size[1])
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError, Image.DecompressionBombError) as e:
        raise InputError(f"not a readable image ({type(e).__name__})", path) from None


def check_image_sizes(images: list[NumberedFile]) -> tuple[int, int]:
    size = image_size(images[0].path)
    for im in images[1:]:
        s = image_size(im.path)
        if s != size:
            raise InputError(f"image size {s[0]}x{s[1]} differs from the first frame's {size[0]}x{size[1]}",
                             im.path)
    return size


def select(n: int, frames: slice | None, root: Path) -> list[int]:
    """Indices picked by a slice (positive step), at least one."""
    if frames is None:
        return list(range(n))
    if not isinstance(frames, slice):
        raise InputError(f"frames must be a slice, got {type(frames).__name__}")
    if frames.step is not None and frames.step <= 0:
        raise InputError("frames: the slice step must be positive")
    idx = list(range(n))[frames]
    if not idx:
        raise InputError(f"frames {frames.start}:{frames.stop}:{frames.step} select no frame of {n}", root)
    return idx


def build_frames(images: list[NumberedFile], image_dir: Path, T_x_cam: np.ndarray, timestamps: np.ndarray,
                 lidar_paths: list[Path] | None, T_cam_lidar: np.ndarray | None, keep: list[int],
                 source: Path) -> list[Frame]:
    """Frames of the selected indices: poses re-based to the first selected camera,
    timestamps relative to it, masks picked up next to the images."""
    T_x_cam = T_x_cam[keep]
    T_world_cam = invert_T(T_x_cam[0])[None] @ T_x_cam
    check_finite_poses(T_world_cam, source, "camera poses")
    t = np.asarray(timestamps, dtype=np.float64)[keep]
    t = t - t[0]
    sky_dir, dyn_dir = mask_dir(image_dir, "sky"), mask_dir(image_dir, "dynamic")
    out = []
    for k, i in enumerate(keep):
        im = images[i]
        sky, dyn = sky_dir / f"{im.name}.png", dyn_dir / f"{im.name}.png"
        lidar = lidar_paths[i] if lidar_paths is not None else None
        out.append(Frame(
            index=k, name=im.name, timestamp=float(t[k]), image_path=im.path, T_world_cam=T_world_cam[k],
            lidar_path=lidar,
            T_world_lidar=(T_world_cam[k] @ T_cam_lidar) if (lidar is not None and T_cam_lidar is not None) else None,
            sky_mask_path=sky if sky.is_file() else None,
            dynamic_mask_path=dyn if dyn.is_file() else None,
        ))
    return out
