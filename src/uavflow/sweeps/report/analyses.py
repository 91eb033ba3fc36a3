"""Per cell: its seeds' test flights pooled, where they fail and how they stand against the
optimal reference of their episodes (2D urban runs only)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from uavflow.sweeps.report.runs import Progress, _eval_flow, _say
from uavflow.sweeps.report.tables import Cell


def failure_analyses(cells: list[Cell]) -> list[tuple[Cell, dict[str, Any], dict[str, Any]]]:
    """Per cell with runs, its seeds' test trajectories pooled and their failure analysis
    (:mod:`uavflow.evaluate.failures`); 2D urban runs on one record only."""
    import numpy as np

    from uavflow.evaluate import load_trajectories
    from uavflow.evaluate.failures import failure_analysis, pool_trajectories

    out = []
    for cell in cells:
        trajs = [load_trajectories(r["test_path"]) for r in cell.rows]
        if not trajs or any(np.asarray(t["position"]).shape[-1] != 2 for t in trajs):
            continue
        first = json.loads((cell.rows[0]["run"] / "config.json").read_text())
        if first["eval_flow"].get("family"):  # the analysis reads one layout's geometry
            continue
        pooled_traj = pool_trajectories(trajs)
        out.append((cell, pooled_traj, failure_analysis(
            pooled_traj, _eval_flow(cell.rows[0]["run"]), first["eval_env"]["target_radius"])))
    return out


REFERENCE_KEYS = ("class", "steps_upper", "t_lower", "t_upper")


def reference_analyses(cells: list[Cell], progress: Progress | None = None
                       ) -> tuple[list[tuple[Cell, dict[str, Any]]], dict[str, Any] | None]:
    """Per cell with runs, its seeds' tests against the optimal reference of their episodes
    (:mod:`uavflow.reference`, pilot-free: the same bounds for every agent), pooled: the
    episode classes, the agent's failures by class and T_RL / T_upper on its successes. The
    reference is computed once per episode set and cached; 2D urban runs only. Second: when
    every trial flew the same test episodes, their classes with any trial's success as
    proof (what is known to be attainable on them), else None."""
    import numpy as np

    from uavflow.evaluate import load_trajectories
    from uavflow.reference.episodes import (
        class_counts,
        compare,
        episode_reference,
        proven_classes,
    )

    out = []
    every: list[tuple[dict[str, Any], dict[str, np.ndarray], Any]] = []
    for cell in cells:
        trajs = [load_trajectories(r["test_path"]) for r in cell.rows]
        if not trajs or any(np.asarray(t["position"]).shape[-1] != 2 for t in trajs):
            continue
        refs = []
        for r, t in zip(cell.rows, trajs, strict=True):
            _say(progress, f"optimal reference of {Path(r['run']).name}'s test episodes")
            base, _, ep = episode_reference(r["test_path"], pilot_guess=False)
            refs.append(base)
            every.append((base, t, ep))
        pooled_ref = {k: np.concatenate([b[k] for b in refs]) for k in REFERENCE_KEYS}
        table = {"outcome": np.concatenate([np.asarray(t["outcome"], str) for t in trajs]),
                 "steps": np.concatenate([np.asarray(t["length"], np.int64) for t in trajs])}
        out.append((cell, compare(pooled_ref, table)))
    if not every or not all(_same_draws(every[0][2], ep) for _, _, ep in every[1:]):
        return out, None
    ref = every[0][0]
    cls = proven_classes(ref, [np.asarray(t["outcome"], str) for _, t, _ in every])
    return out, {"trials": len(every), "episodes": int(cls.size),
                 "reference_classes": class_counts(ref["class"]), "classes": class_counts(cls)}


def _same_draws(a: Any, b: Any) -> bool:
    """Two episode sets with the same starts, targets, headings and frames."""
    import numpy as np

    return all(np.array_equal(getattr(a, k), getattr(b, k))
               for k in ("start", "target", "heading", "frame"))
