"""`gsmap` command line: one click group; each command lives in cli/cmd_<name>.py,
parses and validates its arguments and calls one library function.

Exit codes: 0 success, 1 internal error, 2 bad usage or input (one line, no
traceback unless -v), 3 `locate` ran but could not localize.
"""
from __future__ import annotations

import importlib
import pkgutil
import sys

import click

from gsmap_cli.common import run_guarded, version_report

CONTEXT = {"help_option_names": ["-h", "--help"], "show_default": True, "max_content_width": 100}


@click.group(context_settings=CONTEXT)
@click.option("--version", is_flag=True, is_eager=True, expose_value=False,
              callback=lambda ctx, _p, v: (click.echo(version_report()), ctx.exit()) if v else None,
              help="Show gsmap, torch, CUDA, numba and render-backend versions and exit.")
def cli() -> None:
    """gsmap: 3D Gaussian Splatting maps of driving scenes and centimetre-level
    monocular relocalization against them."""


def _register_commands() -> None:
    import gsmap_cli

    for mod in sorted(pkgutil.iter_modules(gsmap_cli.__path__), key=lambda m: m.name):
        if mod.name.startswith("cmd_"):
            m = importlib.import_module(f"gsmap_cli.{mod.name}")
            for obj in getattr(m, "COMMANDS", []):
                cli.add_command(obj)


_register_commands()


def main(argv: list[str] | None = None) -> None:
    sys.exit(run_guarded(cli, argv))


if __name__ == "__main__":
    main()
