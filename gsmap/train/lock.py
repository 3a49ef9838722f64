"""One build per map folder: MAP/.build.lock created with O_EXCL holding the pid;
a lock whose pid is dead is stale and replaced."""
from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Iterator

from gsmap.errors import LockedError

LOCK_NAME = ".build.lock"


def _alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def acquire(map_dir: Path) -> Path:
    map_dir.mkdir(parents=True, exist_ok=True)
    path = map_dir / LOCK_NAME
    for _ in range(3):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                pid = int(path.read_text().strip() or "0")
            except (OSError, ValueError):
                pid = 0
            if pid != os.getpid() and _alive(pid):
                raise LockedError(f"another build (pid {pid}) is writing this map", map_dir,
                                  f"wait for it to finish, or remove {LOCK_NAME} if that process is not gsmap") from None
            with contextlib.suppress(FileNotFoundError):
                path.unlink()       # stale: its process is gone
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(f"{os.getpid()}\n")
        return path
    raise LockedError("could not take the build lock", map_dir)


def release(path: Path) -> None:
    with contextlib.suppress(FileNotFoundError, ValueError, OSError):
        if int(path.read_text().strip()) == os.getpid():
            path.unlink()


@contextlib.contextmanager
def map_lock(map_dir: Path) -> Iterator[Path]:
    """Hold the build lock of `map_dir`; temp files a killed build left there are removed."""
    from gsmap.io.atomic import remove_stale_temps

    p = acquire(Path(map_dir))
    try:
        remove_stale_temps(map_dir, exclude=("anchors",))   # anchors/ has its own lock (bake-anchors)
        yield p
    finally:
        release(p)
