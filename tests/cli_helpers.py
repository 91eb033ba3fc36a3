"""Run the real ``uavflow`` entry point in-process, so monkeypatches apply."""

from __future__ import annotations

import sys

from uavflow.cli import main


def run_cli(monkeypatch, capsys, *args) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``uavflow ARGS...``."""
    monkeypatch.setattr(sys, "argv", ["uavflow", *map(str, args)])
    try:
        main()
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err
