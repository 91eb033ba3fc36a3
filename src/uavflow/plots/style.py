"""Shared figure conventions: a non-interactive backend and the paper's colours."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; never open a window (CLI, CI, headless servers)

import matplotlib.pyplot as plt  # noqa: E402

from uavflow.io import atomic_path  # noqa: E402

# The paper's colours for the three agents.
AGENT_COLOURS = {"ppo-lstm": "tab:red", "td3": "tab:blue", "ppo": "tab:green"}
OBSTACLE_COLOUR = "red"
FLOW_CMAP = "RdBu_r"



def save_figure(fig: Any, path: str | os.PathLike[str]) -> Path:
    """Write ``fig`` as a PNG atomically and close it (also on error)."""
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)
    return Path(path)


__all__ = ["AGENT_COLOURS", "FLOW_CMAP", "OBSTACLE_COLOUR", "plt", "save_figure"]
