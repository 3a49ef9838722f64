"""Progress bars (tqdm to stderr), switched off by --quiet or when not a TTY in CI."""
from __future__ import annotations

import os
from typing import Iterable, TypeVar

from tqdm.auto import tqdm

T = TypeVar("T")
_STATE = {"enabled": os.environ.get("GSMAP_NO_PROGRESS", "") == ""}


def set_enabled(on: bool) -> None:
    _STATE["enabled"] = on


def bar(it: Iterable[T] | None = None, *, total: int | None = None, desc: str = "", **kw) -> tqdm:
    """A tqdm bar on stderr; disabled under --quiet."""
    return tqdm(it, total=total, desc=desc, disable=not _STATE["enabled"], leave=False, dynamic_ncols=True, **kw)
