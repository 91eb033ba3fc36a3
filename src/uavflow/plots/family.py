"""Figures of an evaluation over a city family's layouts: one panel per layout with its
flights, and the success and crash rates of each layout beside the pooled ones.

Inputs are those of :mod:`uavflow.plots.trajectories` plus ``layout`` (E,), each episode's
index into the layouts flown (the env's ``layout_names``), and the result's summary
(``by_layout``: each layout's episodes and outcome rates).
"""

from __future__ import annotations

import os
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uavflow.errors import UavflowError
from uavflow.flow.dataset import FlowField
from uavflow.plots.flow import colour_limits, draw_flow
from uavflow.plots.style import plt, save_figure
from uavflow.plots.trajectories import (
    OUTCOME_COLOURS,
    _draw_episode,
    _figure,
    _legend,
    pick_episodes,
)


def render_layout_panels(flows: Sequence[tuple[str, FlowField]],
                         traj: Mapping[str, np.ndarray], path: str | os.PathLike[str],
                         per_layout: int = 12, title: str | None = None,
                         by_layout: Mapping[str, Any] | None = None) -> Path:
    """One panel per layout (``flows``: its name and record, in the order ``traj["layout"]``
    indexes): up to ``per_layout`` of its episodes (every outcome present among them) over
    the streamwise velocity at the first one's starting snapshot, with its SR/CR in the
    panel title where ``by_layout`` gives them."""
    if "layout" not in traj:
        raise UavflowError("these trajectories do not say which layout each episode flew "
                           "(the result predates per-layout trajectories: evaluate again)")
    layout = np.asarray(traj["layout"])
    outcomes = np.asarray(traj["outcome"], dtype=str)
    n = len(flows)
    cols = min(3, n)
    rows = int(np.ceil(n / cols))
    fig, axes = _figure(flows[0][1], rows, cols, dpi=110)
    vlim = colour_limits(flows[0][1], "u", np.array([0]))
    im = None
    order = {name: k for k, name in enumerate(("out_of_bounds", "timeout", "crash", "success"))}
    for k, (ax, (name, flow)) in enumerate(zip(axes.flat, flows, strict=False)):
        mine = np.flatnonzero(layout == k)
        label = name
        if by_layout and by_layout.get(name, {}).get("rates"):
            r = by_layout[name]["rates"]
            label += (f": SR {100 * r['success']['rate']:.1f} %, CR "
                      f"{100 * r['crash']['rate']:.1f} % ({by_layout[name]['episodes']} ep.)")
        if mine.size == 0:
            im = draw_flow(ax, flow, 0, "u", vlim=vlim, colorbar=False)
            ax.set_title(f"{label} (no episodes)", fontsize=9)
            continue
        shown = [int(mine[i]) for i in pick_episodes(outcomes[mine], per_layout)]
        im = draw_flow(ax, flow, int(traj["start_frame"][shown[0]]), "u", vlim=vlim,
                       colorbar=False)
        for e in sorted(shown, key=lambda e: order[str(outcomes[e])]):  # successes on top
            _draw_episode(ax, traj, e, None, lw=1.1, alpha=0.9)
        _legend(ax, outcomes[shown], loc="upper right",
                title=f"{len(shown)} of {mine.size} shown")
        ax.set_title(label, fontsize=9)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.colorbar(im, ax=axes, label="u / U∞", shrink=0.8, pad=0.01)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def render_layout_rates(by_layout: Mapping[str, Any], pooled: Mapping[str, Any],
                        path: str | os.PathLike[str], title: str | None = None) -> Path:
    """Success and crash rate of each layout with their Wilson 95 % intervals, and the
    pooled rates as the last pair of bars."""
    names = [n for n, row in by_layout.items() if row.get("rates")]
    if not names:
        raise UavflowError("no layout has episodes to chart")
    rows = [by_layout[n]["rates"] for n in names] + [pooled]
    labels = [*names, "pooled"]
    x = np.arange(len(labels))
    fig, ax = plt.subplots(figsize=(max(5.0, 0.7 * len(labels) + 2.0), 3.6), dpi=120,
                           layout="constrained")
    for offset, outcome in ((-0.2, "success"), (0.2, "crash")):
        rate = np.array([100 * r[outcome]["rate"] for r in rows])
        low = np.array([100 * r[outcome]["low"] for r in rows])
        high = np.array([100 * r[outcome]["high"] for r in rows])
        ax.bar(x + offset, rate, 0.4, yerr=np.vstack([rate - low, high - rate]), capsize=2,
               color=OUTCOME_COLOURS[outcome], label={"success": "SR", "crash": "CR"}[outcome],
               edgecolor="black", linewidth=0.5, error_kw={"lw": 0.8})
    ax.axvline(len(names) - 0.5, color="0.6", lw=0.8, ls=":")
    ax.set_xticks(x, labels, rotation=45 if len(labels) > 6 else 0, ha="right"
                  if len(labels) > 6 else "center")
    ax.set_ylim(0, 105)
    ax.set_ylabel("% of episodes (Wilson 95 %)")
    ax.legend(loc="upper left", fontsize=8, ncol=2)
    ax.grid(axis="y", alpha=0.3)
    if title:  # wrapped to the figure's width
        ax.set_title(textwrap.fill(title, int(11 * fig.get_figwidth())), fontsize=9)
    return save_figure(fig, path)


__all__ = ["render_layout_panels", "render_layout_rates"]
