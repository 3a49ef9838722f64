"""Atomic writes (temp file in the same folder + fsync + rename) and hashing.

A crash or SIGKILL never leaves a half file under the final name: readers see
either the old file, the new one, or none.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any, Iterator

TMP_MARK = ".tmp"      # temp files are ".<stem>.<random>.tmp<suffix>" next to their final name
_TMP_RE = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp(\..*)?$")


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to `path`; on success it is renamed onto `path`.

    Use for libraries that want a filename (cv2.imwrite, h5py, OpenEXR). The
    temp name keeps the extension (or `suffix`) so format detection works.
    """
    from gsmap.errors import GsmapError, WriteError

    path = Path(path)
    sfx = suffix if suffix is not None else "".join(path.suffixes)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f"{TMP_MARK}{sfx}", dir=path.parent)
    except OSError as e:
        raise WriteError.from_oserror(e, path) from None
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp creates 0600; give the final file the permissions a plain open() would.
    os.chmod(tmp_path, 0o666 & ~_umask())
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp_path, path)
    except BaseException as e:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        # A full disk or a read-only folder is the user's to fix: one line naming the file.
        if isinstance(e, OSError) and not isinstance(e, GsmapError):
            raise WriteError.from_oserror(e, path) from None
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_all(items: list[tuple[str | Path, bytes]]) -> list[Path]:
    """Write several files so that either all of them are replaced or none is:
    every temp file is written and synced before the first rename (a full disk
    fails before any old file is touched). A kill between the renames can still
    leave a mix; callers write the file naming the others (a manifest) last."""
    from contextlib import ExitStack

    paths = [Path(p) for p, _ in items]
    with ExitStack() as stack:
        temps = [stack.enter_context(_staged(p, data)) for p, data in items]
        for tmp, path in zip(temps, paths):
            os.replace(tmp, path)
    return paths


@contextlib.contextmanager
def _staged(path: Path, data: bytes) -> Iterator[Path]:
    """A synced temp file holding `data` next to `path`, removed on exit unless renamed."""
    from gsmap.errors import WriteError

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f"{TMP_MARK}{''.join(path.suffixes)}", dir=path.parent)
    except OSError as e:
        raise WriteError.from_oserror(e, path) from None
    tmp_path = Path(tmp)
    try:
        try:
            os.fchmod(fd, 0o666 & ~_umask())
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        except OSError as e:
            raise WriteError.from_oserror(e, path) from None
        yield tmp_path
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False, allow_nan=False) + "\n")


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while True:
            b = fh.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def remove_stale_temps(folder: str | Path, exclude: tuple[str, ...] = ()) -> list[Path]:
    """Delete the temp files that killed writers left under `folder` (recursively,
    except in the top-level subfolders named in `exclude`, which others lock).

    Only for a writer that holds the folder's lock: no other process can be
    between mkstemp and rename there. Returns what was removed."""
    removed = []
    root = Path(folder)
    if not root.is_dir():
        return removed
    for dirpath, dirs, files in os.walk(root):
        if Path(dirpath) == root:
            dirs[:] = [d for d in dirs if d not in exclude]
        for name in files:
            if _TMP_RE.match(name):
                p = Path(dirpath) / name
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()
                    removed.append(p)
    return removed
