"""Path safety for data folders handed over by someone else (maps, anchor sets).

A manifest names files relative to its folder. A hostile manifest could name
`../../etc/passwd`, an absolute path, or a symlink that leads out of the folder;
`safe_child` refuses all three before anything is opened, so nothing outside
the folder is ever read or written.
"""
from __future__ import annotations

from pathlib import Path, PurePosixPath, PureWindowsPath

from gsmap.errors import InputError


def safe_child(root: str | Path, rel: str, *, manifest: str | Path | None = None, must_exist: bool = True) -> Path:
    """Resolve `rel` (a manifest entry) inside `root`, or raise InputError.

    Refused: empty names, absolute paths (POSIX or Windows style), any `..`
    component, backslashes, and paths whose real location (after following
    symlinks) is outside `root`'s real location.
    Args:
        root: the data folder (e.g. MAP/).
        rel: the relative path written in the manifest ("nodes/background.safetensors").
        manifest: the file that holds `rel`, named in the error message.
        must_exist: also refuse a path that does not exist.
    Returns: the resolved absolute path.
    """
    where = manifest if manifest is not None else root
    if not isinstance(rel, str) or not rel:
        raise InputError(f"empty or non-string file name {rel!r}", where)
    if "\\" in rel or "\x00" in rel:
        raise InputError(f"file name {rel!r} holds a backslash or NUL byte", where)
    if PurePosixPath(rel).is_absolute() or PureWindowsPath(rel).is_absolute() or PureWindowsPath(rel).drive:
        raise InputError(f"absolute path {rel!r} is not allowed; paths must be relative to the folder", where)
    if ".." in PurePosixPath(rel).parts:
        raise InputError(f"path {rel!r} contains '..'; paths must stay inside the folder", where)
    try:
        root_real = Path(root).resolve()
        real = (Path(root) / rel).resolve()
        if not real.is_relative_to(root_real):
            raise InputError(f"{rel!r} points outside the folder (to {real}); symlinks out of the folder are refused", where)
        if must_exist and not real.exists():
            raise InputError(f"file {rel!r} named in the manifest is missing", where)
    except OSError as e:  # name too long, symlink loop, permission denied
        raise InputError(f"cannot resolve {rel[:80]!r} ({e.strerror or e})", where) from None
    return real
