"""Shared CLI pieces: verbosity options, logging to stderr, the error guard."""
from __future__ import annotations

import errno
import functools
import logging
import sys
import traceback
from typing import Any, Callable

import click

from gsmap.errors import GsmapError, InputError, WriteError

_WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM}

log = logging.getLogger("gsmap")
_VERBOSE = {"on": False}


def verbosity(f: Callable) -> Callable:
    """Add -v/--verbose and --quiet to a command; sets up logging to stderr."""

    @click.option("-v", "--verbose", is_flag=True, help="More logs; tracebacks on errors.")
    @click.option("--quiet", is_flag=True, help="Only errors; no progress bars.")
    @functools.wraps(f)
    def wrapper(*args: Any, verbose: bool, quiet: bool, **kwargs: Any) -> Any:
        _VERBOSE["on"] = verbose
        level = logging.DEBUG if verbose else (logging.ERROR if quiet else logging.INFO)
        logging.basicConfig(level=level, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s", force=True)
        for noisy in ("faiss", "faiss.loader", "numba", "matplotlib", "PIL"):
            logging.getLogger(noisy).setLevel(logging.WARNING)
        import os

        from gsmap import progress

        progress.set_enabled(not quiet and not os.environ.get("GSMAP_NO_PROGRESS"))
        return f(*args, **kwargs)

    return wrapper


def run_guarded(cli: click.Group, argv: list[str] | None) -> int:
    """Run the click group; map errors to exit codes (design §1)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    verbose = "-v" in argv or "--verbose" in argv
    try:
        rc = cli.main(args=argv, standalone_mode=False)
        # click returns the code of a click.exceptions.Exit instead of raising it here
        return rc if isinstance(rc, int) else 0
    except click.exceptions.Exit as e:
        return int(e.exit_code or 0)
    except click.ClickException as e:
        e.show()
        return 2
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        return 130
    except InputError as e:
        if verbose:
            traceback.print_exc()
        click.echo(f"error: {e.line()}", err=True)
        return 2
    except GsmapError as e:
        if verbose:
            traceback.print_exc()
        click.echo(f"error: {e}", err=True)
        return int(getattr(e, "exit_code", 1))
    except OSError as e:
        if e.errno not in _WRITE_ERRNOS:
            return _internal(e, verbose)
        # A full disk, a read-only folder or a permission outside gsmap's own checks (mkdir, the lock file).
        if verbose:
            traceback.print_exc()
        where = e.filename if e.filename is not None else "?"
        if e.errno in (errno.EACCES, errno.EPERM):
            click.echo(f"error: {where}: {e.strerror} (check the file's permissions)", err=True)
        else:
            click.echo(f"error: {WriteError.from_oserror(e, where).line()}", err=True)
        return 2
    except KeyboardInterrupt:
        click.echo("interrupted", err=True)
        return 130
    except Exception as e:  # internal error
        return _internal(e, verbose)


def _internal(e: BaseException, verbose: bool) -> int:
    if verbose:
        traceback.print_exc()
    click.echo(f"internal error: {type(e).__name__}: {e} (run with -v for the traceback)", err=True)
    return 1


def version_report() -> str:
    import gsmap

    lines = [f"gsmap {gsmap.__version__}"]
    try:
        import torch

        cuda = torch.cuda.is_available()
        lines.append(f"torch {torch.__version__} (CUDA {'available: ' + torch.cuda.get_device_name(0) if cuda else 'not available'})")
    except Exception as e:  # pragma: no cover
        lines.append(f"torch: not importable ({e})")
    try:
        import numba

        lines.append(f"numba {numba.__version__}")
    except Exception:
        lines.append("numba: not installed")
    try:
        from gsmap.render import available_backends

        lines.append("render backends: " + ", ".join(available_backends()))
    except Exception as e:
        lines.append(f"render backends: unavailable ({type(e).__name__})")
    return "\n".join(lines)


def emit_json(obj: Any) -> None:
    import json

    click.echo(json.dumps(obj, indent=2, allow_nan=False))
