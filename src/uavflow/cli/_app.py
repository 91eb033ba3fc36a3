"""The root typer app and the consoles shared by every command module."""

from __future__ import annotations

import json
from typing import Any

import typer
from rich.console import Console

from uavflow import __version__

console = Console()
err_console = Console(stderr=True)

app = typer.Typer(
    name="uavflow",
    help="Train and judge deep-RL navigation of UAVs through turbulent urban flow.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"uavflow {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """Train and judge deep-RL navigation of UAVs through turbulent urban flow."""


def print_json(obj: Any) -> None:
    """Machine-readable output for pipelines: plain JSON on stdout, nothing else."""
    typer.echo(json.dumps(obj, indent=2, default=str))
