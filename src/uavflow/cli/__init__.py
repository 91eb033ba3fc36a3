"""The ``uavflow`` command line: a thin typer layer over the library.

Each sub-module adds its commands to :data:`app`; no logic lives here beyond
turning :class:`uavflow.errors.UavflowError` into one line on stderr and exit 2.
"""

from __future__ import annotations

import sys

import typer

from uavflow.cli._app import app, err_console
from uavflow.errors import UavflowError

# Command modules register themselves on import (order = order in --help).
from uavflow.cli import flow as _flow  # noqa: E402,F401  isort: skip
from uavflow.cli import train as _train  # noqa: E402,F401  isort: skip
from uavflow.cli import ingest as _ingest  # noqa: E402,F401  isort: skip
from uavflow.cli import evaluate as _evaluate  # noqa: E402,F401  isort: skip
from uavflow.cli import validate as _validate  # noqa: E402,F401  isort: skip


def main() -> None:
    """Console-script entry point."""
    try:
        code = app(standalone_mode=False)  # a typer.Exit(n) comes back as n
    except UavflowError as exc:
        err_console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        sys.exit(2)
    except typer.Abort:
        err_console.print("[bold red]aborted[/]")
        sys.exit(130)
    except KeyboardInterrupt:
        err_console.print("[bold red]interrupted[/]")
        sys.exit(130)
    except SystemExit:
        raise
    except Exception as exc:  # click usage errors and the like
        import click

        if isinstance(exc, click.exceptions.ClickException):
            exc.show()
            sys.exit(exc.exit_code)
        raise
    if isinstance(code, int) and code:
        sys.exit(code)


__all__ = ["app", "main"]
