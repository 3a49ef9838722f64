"""Image reading and writing: float32 RGB in [0,1] inside, uint8 PNG on disk."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from gsmap.errors import InputError
from gsmap.io.atomic import atomic_path


def read_rgb(path: str | Path) -> np.ndarray:
    """Read a colour, grayscale, 8/16-bit PNG or JPEG (EXIF orientation applied)
    as float32 RGB [H,W,3] in [0,1]; RGBA drops alpha."""
    path = Path(path)
    if not path.is_file():
        raise InputError("image not found", path)
    _refuse_truncated(path)
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
    if img is None:
        raise InputError("not a readable image (corrupt or unsupported format)", path)
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    else:
        img = img[:, :, ::-1]
    if path.suffix.lower() in (".jpg", ".jpeg"):
        # IMREAD_UNCHANGED ignores EXIF orientation; re-read honouring it.
        col = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if col is not None:
            img = col[:, :, ::-1]
    scale = 65535.0 if img.dtype == np.uint16 else 255.0
    return np.ascontiguousarray(img, dtype=np.float32) / scale


# EXIF orientations that turn the stored image by 90 degrees (width and height swap when applied).
_TRANSPOSED = {5, 6, 7, 8}


def image_size(path: str | Path) -> tuple[int, int]:
    """(width, height) of an image as it is displayed (EXIF orientation applied),
    from its header only: nothing is decoded, so a huge image costs nothing."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise InputError("image not found", path)
    try:
        with Image.open(path) as im:
            w, h = im.size
            # read_rgb applies the EXIF orientation of JPEGs (as cv2.imread and hloc do), not of PNGs.
            orientation = im.getexif().get(0x0112, 1) if im.format == "JPEG" else 1
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError):
        raise InputError("not a readable image (corrupt or unsupported format)", path) from None
    return (h, w) if orientation in _TRANSPOSED else (w, h)


def _refuse_truncated(path: Path) -> None:
    """Catch truncated PNG/JPEG files before libpng/libjpeg print their own
    messages to stderr (the user gets one line from us instead)."""
    with open(path, "rb") as fh:
        head = fh.read(8)
        fh.seek(0, 2)
        size = fh.tell()
        fh.seek(max(0, size - 32))
        tail = fh.read()
    if head.startswith(b"\x89PNG\r\n\x1a\n") and b"IEND" not in tail:
        raise InputError("truncated PNG (no IEND chunk at the end)", path, "re-export the image")
    if head.startswith(b"\xff\xd8") and not tail.rstrip(b"\x00").endswith(b"\xff\xd9"):
        raise InputError("truncated JPEG (no end-of-image marker)", path, "re-export the image")


def read_mask(path: str | Path) -> np.ndarray:
    """uint8 mask PNG -> bool [H,W] (True where >= 128)."""
    path = Path(path)
    m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if m is None:
        raise InputError("not a readable mask image", path)
    return m >= 128


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    return (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def write_rgb(path: str | Path, rgb: np.ndarray) -> Path:
    """float RGB [H,W,3] in [0,1] (or uint8) -> PNG/JPEG, atomically."""
    img = rgb if rgb.dtype == np.uint8 else to_uint8(rgb)
    if img.ndim == 3:
        img = img[:, :, ::-1]
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(img)):
            raise OSError(f"could not write image {path}")
    return Path(path)


def write_mask(path: str | Path, mask: np.ndarray) -> Path:
    """bool [H,W] -> uint8 PNG (255 = set), atomically."""
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), (np.asarray(mask) > 0).astype(np.uint8) * 255):
            raise OSError(f"could not write mask {path}")
    return Path(path)
