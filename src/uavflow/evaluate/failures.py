"""Where and how evaluation episodes fail: the failure analysis of a test.

From an evaluation's trajectories (``<result>.trajectories.npz``) and its flow record:

- each failed episode's **outcome**; for ``out_of_bounds`` the **edge** it left by
  (``ground``: below the domain's floor, ``top``, ``upstream``: the inflow side, x < x_min,
  ``downstream``: the outflow side), for ``crash`` the **building** it hit (the nearest
  obstacle, numbered in order of x), for ``timeout`` the **distance** left to the target's
  edge;
- the **failure rate by target position**: the targets' extent split into a grid of bins,
  every episode counted in the bin of its target, so a part of the target area the pilot
  cannot reach shows as a hot bin.

Several seeds' tests of one agent pool by concatenating their trajectories
(:func:`pool_trajectories`); the counts then add up.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from uavflow.flow.dataset import FlowField

FAILURES = ("crash", "out_of_bounds", "timeout")
EDGES = ("ground", "top", "upstream", "downstream")
#: Target-position bins across x and y.
TARGET_BINS = (4, 2)
#: A timeout ending within this many target radii of the target's edge counts as "near".
NEAR_RADII = 2.0


def end_positions(traj: Mapping[str, np.ndarray]) -> np.ndarray:
    """Each episode's last position ``(E, 2)``."""
    pos = np.asarray(traj["position"])
    return pos[np.arange(pos.shape[0]), np.asarray(traj["length"])][:, :2]


def exit_edges(ends: np.ndarray, bounds: tuple[float, float, float, float]) -> np.ndarray:
    """The domain edge each point is furthest beyond (its exit edge), as names."""
    xmin, xmax, ymin, ymax = bounds
    beyond = np.stack([ymin - ends[:, 1], ends[:, 1] - ymax, xmin - ends[:, 0],
                       ends[:, 0] - xmax], axis=1)
    return np.asarray(EDGES)[np.argmax(beyond, axis=1)]


def nearest_building(ends: np.ndarray, flow: FlowField) -> np.ndarray:
    """1-based index of the obstacle (boxes by xmin, then circles) nearest to each point."""
    boxes = flow.obstacles[np.argsort(flow.obstacles[:, 0])] if len(flow.obstacles) else \
        np.zeros((0, 4))
    dist = []
    for x0, x1, y0, y1 in boxes:
        dx = np.maximum(np.maximum(x0 - ends[:, 0], ends[:, 0] - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - ends[:, 1], ends[:, 1] - y1), 0.0)
        dist.append(np.hypot(dx, dy))
    for xc, yc, r in flow.circles:
        dist.append(np.maximum(np.hypot(ends[:, 0] - xc, ends[:, 1] - yc) - r, 0.0))
    if not dist:
        return np.zeros(len(ends), dtype=np.int64)
    return np.argmin(np.stack(dist, axis=1), axis=1) + 1


def pool_trajectories(trajs: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Several tests' trajectories as one (the keys the analysis needs)."""
    keys = ("position", "length", "outcome", "target", "start_frame")
    steps = max(np.asarray(t["position"]).shape[1] for t in trajs)

    def pad(a: np.ndarray) -> np.ndarray:
        width = [(0, 0)] * a.ndim
        width[1] = (0, steps - a.shape[1])
        return np.pad(a, width, mode="edge")

    return {k: np.concatenate([pad(np.asarray(t[k])) if k == "position" else
                               np.asarray(t[k]) for t in trajs]) for k in keys}


def _bins(values: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = float(values.min()), float(values.max())
    edges = np.linspace(lo, hi if hi > lo else lo + 1e-9, count + 1)
    return edges, np.clip(np.searchsorted(edges, values, side="right") - 1, 0, count - 1)


def failure_analysis(traj: Mapping[str, np.ndarray], flow: FlowField, target_radius: float,
                     bins: tuple[int, int] = TARGET_BINS) -> dict[str, Any]:
    """The failure analysis of one (possibly pooled) test, as plain numbers.

    Keys: ``episodes``, ``failures``, ``outcomes`` (count per failure outcome),
    ``edges`` (out-of-bounds count per exit edge), ``buildings`` (crash count per
    building, ``"1"``, ``"2"``, ... in order of x), ``timeout`` (median and max distance
    left to the target's edge, and how many ended within :data:`NEAR_RADII` radii of it),
    and ``by_target``: ``x_edges``, ``y_edges``, per-bin ``episodes`` and ``failures``
    (lists of rows, y then x) over the targets' extent."""
    outcome = np.asarray(traj["outcome"], dtype=str)
    ends = end_positions(traj)
    target = np.asarray(traj["target"])[:, :2]
    failed = outcome != "success"
    oob, crash, timeout = (outcome == k for k in ("out_of_bounds", "crash", "timeout"))
    edges = exit_edges(ends[oob], flow.bounds)
    hit = nearest_building(ends[crash], flow)
    left = np.maximum(np.hypot(*(ends[timeout] - target[timeout]).T) - target_radius, 0.0)
    x_edges, bx = _bins(target[:, 0], bins[0])
    y_edges, by = _bins(target[:, 1], bins[1])
    n_all, n_fail = np.zeros(bins[::-1], np.int64), np.zeros(bins[::-1], np.int64)
    np.add.at(n_all, (by, bx), 1)
    np.add.at(n_fail, (by[failed], bx[failed]), 1)
    return {
        "episodes": int(outcome.size), "failures": int(failed.sum()),
        "outcomes": {k: int((outcome == k).sum()) for k in FAILURES},
        "edges": {k: int((edges == k).sum()) for k in EDGES},
        "buildings": {str(b): int((hit == b).sum()) for b in
                      range(1, len(flow.obstacles) + len(flow.circles) + 1)},
        "timeout": {"count": int(timeout.sum()),
                    "median_distance": float(np.median(left)) if left.size else None,
                    "max_distance": float(left.max()) if left.size else None,
                    "near": int((left <= NEAR_RADII * target_radius).sum()),
                    "near_radii": NEAR_RADII},
        "by_target": {"x_edges": x_edges.tolist(), "y_edges": y_edges.tolist(),
                      "episodes": n_all.tolist(), "failures": n_fail.tolist()},
    }


def _pct(k: int, n: int) -> str:
    return f"{k} ({100 * k / n:.1f} %)" if n else "0"


def failure_row(label: str, a: Mapping[str, Any]) -> str:
    """One markdown table row of :func:`failure_analysis` (see :data:`FAILURE_HEADER`)."""
    n = a["episodes"]
    edges = ", ".join(f"{k} {v}" for k, v in a["edges"].items() if v) or "-"
    hits = ", ".join(f"#{k} {v}" for k, v in a["buildings"].items() if v) or "-"
    t = a["timeout"]
    tout = (f"{t['count']}: median {t['median_distance']:.2f} h left, {t['near']} within "
            f"{t['near_radii']:g} R" if t["count"] else "0")
    rates = np.asarray(a["by_target"]["failures"]) / np.maximum(
        np.asarray(a["by_target"]["episodes"]), 1)
    iy, ix = np.unravel_index(int(np.argmax(rates)), rates.shape)
    xe, ye = a["by_target"]["x_edges"], a["by_target"]["y_edges"]
    worst = (f"{100 * rates[iy, ix]:.0f} % at x {xe[ix]:.1f}-{xe[ix + 1]:.1f}, "
             f"y {ye[iy]:.1f}-{ye[iy + 1]:.1f}")
    return (f"| {label} | {n} | {_pct(a['failures'], n)} | {_pct(a['outcomes']['crash'], n)}: "
            f"{hits} | {_pct(a['outcomes']['out_of_bounds'], n)}: {edges} | {tout} "
            f"| {worst} |")


FAILURE_HEADER = (
    "| agent | test episodes | failures | crashes: building | out of bounds: edge "
    "| timeouts: distance left | worst target bin (failure rate) |\n"
    "|---|---:|---|---|---|---|---|")

__all__ = ["EDGES", "FAILURES", "FAILURE_HEADER", "end_positions", "exit_edges",
           "failure_analysis", "failure_row", "nearest_building", "pool_trajectories"]
