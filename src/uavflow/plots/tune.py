"""The search's figure (``uavflow tune``): every trial's score against each searched knob.

One panel per knob. A trial that ran to the end is a filled dot at its validation score (the
best ringed); a trial ASHA stopped is a hollow dot at its last training-time score, so the
two kinds of score are never mistaken for one another. A choice knob puts its values on
evenly spaced positions, a trial's dot shifted sideways by a fixed offset so that equal
values do not hide each other; a log-uniform knob has a log axis.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from uavflow.plots.style import plt, save_figure

COLUMNS = 4


def _x(kind: str, dim: dict[str, Any], value: Any, index: int, count: int) -> float:
    if kind != "choice":
        return float(value)
    spread = 0.5 * ((index + 0.5) / max(count, 1) - 0.5)  # within +-0.25 of the position
    return dim["choice"].index(value) + spread


def render_trials(space: dict[str, dict[str, Any]], rows: list[dict[str, Any]],
                  best: dict[str, Any] | None, path: str | os.PathLike[str], *, title: str,
                  metric: str, steps: int, label: Callable[[Any], str] = str) -> Path:
    """Write the figure of ``rows`` (``uavflow tune``'s trial rows: ``trial``, ``params``,
    ``score``, ``val_score``) over ``space`` (a tune spec's); ``label`` writes a choice."""
    keys = list(space)
    nrows = math.ceil(len(keys) / COLUMNS)
    ncols = min(COLUMNS, len(keys))
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.2 * ncols, 2.6 * nrows), squeeze=False,
                             sharey=True, constrained_layout=True)
    for ax, key in zip(axes.flat, keys, strict=False):
        dim = space[key]
        kind = next(iter(dim))
        for i, r in enumerate(rows):
            value = r["params"].get(key)
            if value is None:
                continue
            x = _x(kind, dim, value, i, len(rows))
            if r["val_score"] is not None:
                ax.plot(x, r["val_score"], "o", color="tab:red", ms=5)
                if best is not None and r["trial"] == best["trial"]:
                    ax.plot(x, r["val_score"], "o", mfc="none", mec="k", ms=10, mew=1.5)
            elif r["score"] is not None:
                ax.plot(x, r["score"], "o", mfc="none", mec="0.45", ms=5)
        if kind == "choice":
            ax.set_xticks(range(len(dim["choice"])),
                          [label(v) for v in dim["choice"]])
            ax.set_xlim(-0.5, len(dim["choice"]) - 0.5)
        elif kind == "loguniform":
            from matplotlib.ticker import NullFormatter

            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())  # minor labels overlap
        ax.set_title(key.removeprefix("agent."), fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(keys):]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel(metric)
    done = sum(r["val_score"] is not None for r in rows)
    fig.suptitle(f"{title}: {len(rows)} trials; filled = validation {metric} of the "
                 f"{done} that ran to {steps:,} env steps (ringed: best), hollow = "
                 "last training-time score of a stopped trial", fontsize=9)
    return save_figure(fig, path)
