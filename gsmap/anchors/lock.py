"""An exclusive lock file (O_CREAT|O_EXCL holding the owner's pid and host), so
two bakes never write one anchor folder at once; a lock left by a killed
process (its pid no longer alive on this host) is detected and taken over.
"""
from __future__ import annotations

import contextlib
import json
import os
import socket
from pathlib import Path
from typing import Iterator

from gsmap.errors import LockedError


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def _try_create(path: Path) -> bool:
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w") as fh:
        json.dump({"pid": os.getpid(), "host": socket.gethostname()}, fh)
    return True


def _owner(path: Path) -> dict | None:
    try:
        d = json.loads(path.read_text())
        return d if isinstance(d, dict) and isinstance(d.get("pid"), int) else None
    except (OSError, ValueError):
        return None


@contextlib.contextmanager
def folder_lock(folder: str | Path, name: str = ".lock") -> Iterator[Path]:
    """Hold `folder/name` for the duration; LockedError if a live process holds it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    for _ in range(3):
        if _try_create(path):
            break
        owner = _owner(path)
        same_host = owner is not None and owner.get("host") == socket.gethostname()
        if owner is not None and (not same_host or _alive(owner["pid"])):
            where = f"pid {owner['pid']}" + ("" if same_host else f" on {owner.get('host')}")
            raise LockedError(f"another bake holds the lock ({where})", path,
                              hint="wait for it to finish, or delete the lock file if that process is gone")
        if owner is None:
            # unreadable: a writer may be between create and write; only a stale
            # (old) empty file is taken over
            with contextlib.suppress(OSError):
                import time

                if time.time() - path.stat().st_mtime < 5:
                    raise LockedError("the lock file is being created by another process", path)
        with contextlib.suppress(FileNotFoundError):
            path.unlink()  # stale: its owner died
    else:
        raise LockedError("could not take the lock", path)
    try:
        yield path
    finally:
        with contextlib.suppress(FileNotFoundError):
            if (_owner(path) or {}).get("pid") == os.getpid():
                path.unlink()
