"""Progress bars (tqdm to stderr), switched off by --quiet, GSMAP_NO_PROGRESS or a non-TTY stderr."""
from __future__ import annotations

import os
from typing import Iterable, TypeVar

from tqdm.auto import tqdm

T = TypeVar("T")
_STATE = {"enabled": os.environ.get("GSMAP_NO_PROGRESS", "") == ""}


def set_enabled(on: bool) -> None:
    _STATE["enabled"] = on


def bar(it: Iterable[T] | None = None, *, total: int | None = None, desc: str = "", **kw) -> tqdm:
    """A tqdm bar on stderr; disabled under --quiet, and when stderr is not a terminal (a log
    file or CI would otherwise get every redraw as text)."""
    # disable=None is tqdm's "off unless the stream is a TTY"
    return tqdm(it, total=total, desc=desc, disable=True if not _STATE["enabled"] else None, leave=False,
                dynamic_ncols=True, **kw)
