"""Strict reading of KITTI's small text files: every failure is one InputError line.

The parsers built on these helpers must never raise anything but InputError on
any byte content (issue #8), so all decoding, number parsing and shape checks
go through here.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from gsmap.errors import InputError

# Plain decimal/scientific numbers only: float() would also take "nan", "inf",
# "1_000" and non-ASCII digits, none of which belong in a KITTI file.
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?", re.ASCII)


def read_bytes(path: str | Path, what: str = "file") -> bytes:
    path = Path(path)
    if not path.exists():
        raise InputError(f"{what} not found", path)
    if not path.is_file():
        raise InputError(f"{what} is not a regular file", path)
    try:
        return path.read_bytes()
    except OSError as e:
        raise InputError(f"cannot read {what}: {e.strerror}", path) from None


def decode_text(data: bytes, path: str | Path) -> str:
    """UTF-8 text (a BOM is tolerated); NUL bytes or undecodable bytes are refused."""
    if b"\x00" in data:
        raise InputError("binary data where a text file was expected (NUL byte)", path)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise InputError(f"not UTF-8 text (bad byte at offset {e.start})", path) from None
    return text


def read_text(path: str | Path, what: str = "file") -> str:
    return decode_text(read_bytes(path, what), path)


def parse_number(token: str, path: str | Path, where: str) -> float:
    """One finite float; `where` says where it sits ("line 3, value 7")."""
    t = token.strip()
    if t.lower().lstrip("+-") in ("nan", "inf", "infinity"):
        raise InputError(f"{where}: non-finite value {t!r}", path)
    if not _NUMBER.fullmatch(t):
        shown = t if len(t) <= 20 else t[:20] + "..."
        raise InputError(f"{where}: not a number: {shown!r}", path)
    v = float(t)
    if not np.isfinite(v):
        raise InputError(f"{where}: value {t!r} overflows a float", path)
    return v


def parse_numbers(tokens: list[str], path: str | Path, where: str) -> np.ndarray:
    """Finite float64 array of the tokens (error names the first bad one)."""
    out = np.empty(len(tokens), dtype=np.float64)
    for i, tok in enumerate(tokens):
        out[i] = parse_number(tok, path, f"{where}, value {i + 1}")
    return out


def numeric_rows(text: str, path: str | Path, ncols: int | tuple[int, ...], *,
                 comments: str | None = None, what: str = "rows") -> np.ndarray:
    """Whitespace-separated numeric table, one row a line, blank lines skipped.

    `ncols` is the required column count (or the accepted counts); all rows
    must have the same count. Returns float64 [N, ncols]. Empty -> InputError.
    """
    allowed = (ncols,) if isinstance(ncols, int) else tuple(ncols)
    rows: list[np.ndarray] = []
    width = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or (comments and s.startswith(comments)):
            continue
        toks = s.split()
        if len(toks) not in allowed or (width is not None and len(toks) != width):
            want = " or ".join(str(a) for a in allowed) if width is None else str(width)
            raise InputError(f"line {lineno}: expected {want} values, got {len(toks)}", path)
        width = len(toks)
        rows.append(parse_numbers(toks, path, f"line {lineno}"))
    if not rows:
        raise InputError(f"no {what} in file (empty)", path)
    return np.stack(rows)


def check_rotation(R: np.ndarray, path: str | Path, what: str, tol: float = 1e-3) -> None:
    """Refuse a 3x3 block that is not a rotation (KITTI prints ~7 digits, so 1e-3 is generous)."""
    with np.errstate(all="ignore"):
        err = float(np.abs(R.T @ R - np.eye(3)).max())
        det = float(np.linalg.det(R)) if np.all(np.isfinite(R)) else float("nan")
    if not (np.isfinite(err) and err < tol and abs(det - 1.0) < tol):
        raise InputError(f"{what} is not a rotation matrix (|R^T R - I| = {err:.3g}, det = {det:.4g})", path)


def as_rotation(R: np.ndarray, path: str | Path, what: str, tol: float = 1e-3) -> np.ndarray:
    """Check a 3x3 block (`check_rotation`) and return the nearest rotation (SVD).

    KITTI's 7-digit matrices are orthonormal only to ~1e-7; projecting once makes
    every later inverse-by-transpose exact (frame 0 of a drive is exactly I).
    """
    check_rotation(R, path, what, tol)
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt  # det(R) ~ 1 was checked, so this is a proper rotation


def rows_to_T(rows: np.ndarray, path: str | Path, what: str = "pose") -> np.ndarray:
    """[N,12] row-major 3x4 -> [N,4,4], each rotation block checked."""
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :4] = rows.reshape(-1, 3, 4)
    for i, Ti in enumerate(T):
        Ti[:3, :3] = as_rotation(Ti[:3, :3], path, f"{what} on row {i + 1}")
    return T


def check_finite_poses(T: np.ndarray, path: str | Path, what: str) -> np.ndarray:
    """Derived poses can overflow from huge (but finite) inputs: refuse them."""
    if not np.all(np.isfinite(T)):
        bad = int(np.argwhere(~np.isfinite(T).all(axis=(-1, -2))).ravel()[0]) if T.ndim == 3 else 0
        raise InputError(f"{what}: non-finite result (values too large?) at frame {bad}", path)
    return T
