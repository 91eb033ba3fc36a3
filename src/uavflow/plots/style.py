"""Shared figure conventions: a non-interactive backend and the paper's colours."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # files only; never open a window (CLI, CI, headless servers)

import matplotlib.pyplot as plt  # noqa: E402

# The paper's colours for the three agents.
AGENT_COLOURS = {"ppo-lstm": "tab:red", "td3": "tab:blue", "ppo": "tab:green"}
OBSTACLE_COLOUR = "red"
FLOW_CMAP = "RdBu_r"

__all__ = ["AGENT_COLOURS", "FLOW_CMAP", "OBSTACLE_COLOUR", "plt"]
