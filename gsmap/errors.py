"""Errors a user can act on.

`InputError` is bad usage or bad input: the CLI prints its one line and exits
with code 2 (no traceback unless -v). Everything else is an internal error
(exit 1).
"""
from __future__ import annotations

from pathlib import Path


class GsmapError(Exception):
    """Base class of gsmap's own errors."""


class InputError(GsmapError):
    """Bad input: says what is wrong, in which file, and what to do.

    Args:
        problem: what is wrong ("expected 30 values, got 29").
        path: the file or folder at fault, if any.
        hint: what the user can do about it.
    """

    exit_code = 2

    def __init__(self, problem: str, path: str | Path | None = None, hint: str | None = None):
        self.problem = problem
        self.path = Path(path) if path is not None else None
        self.hint = hint
        super().__init__(self.line())

    def line(self) -> str:
        msg = f"{self.path}: {self.problem}" if self.path is not None else self.problem
        if self.hint:
            msg += f" ({self.hint})"
        return msg.replace("\n", " ")


class WriteError(InputError):
    """An output could not be written (disk full, read-only folder): exit 2, the
    file named, what was there before left as it was."""

    strerror: str | None = None

    @classmethod
    def from_oserror(cls, e: OSError, path: str | Path) -> "WriteError":
        import errno

        if e.errno in (errno.ENOSPC, errno.EDQUOT):
            hint = "the disk is full: free some space or write to another folder"
        elif e.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
            hint = "the folder is read-only: write to another folder"
        else:
            hint = "check the disk and the folder's permissions"
        err = cls(f"cannot write ({e.strerror or e})", path, hint)
        err.strerror = e.strerror    # the OS's reason, for callers that word their own message
        return err


class LockedError(InputError):
    """Another process holds the output folder."""


class NotLocalizedError(GsmapError):
    """locate ran but could not localize (exit code 3)."""

    exit_code = 3
