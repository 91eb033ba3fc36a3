"""Choose a run's checkpoint on validation episodes, never on the test episodes.

``best.pt`` is the checkpoint with the highest success rate among the training-time
evaluations (100 episodes each by default, a few hundred of them per run). On a plateau the
maximum of hundreds of noisy 100-episode rates is mostly noise: a checkpoint that scored
0.99 once may fly 0.89 on 1000 fresh episodes. :func:`select_checkpoint` re-evaluates the
``candidates`` checkpoints with the highest training-time scores (plus ``last``) on
``episodes`` validation episodes of their own seed, picks the best of those and copies it to
``checkpoints/selected.pt`` (the table of candidates beside it, ``selected.json``).

A run trained on a city family validates on the family's validation layouts and is tested
on its test layouts, so validation and test never share a city.

Three disjoint episode sets on the held-out record: training-time evaluations (the run's
``training.eval_seed``, 1000003 by default), validation (:data:`VALIDATION_SEED`) and the
test episodes of ``uavflow eval`` (seed 0). Seeds of the sub-envs are ``seed + i`` for
``i < num_envs``, so sets whose seeds are more than ``num_envs`` apart never share an episode.
"""

from __future__ import annotations

import csv
import os
import shutil
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from uavflow.errors import UavflowError
from uavflow.evaluate.evaluation import DEFAULT_ENVS, evaluate_run, open_run
from uavflow.io import atomic_path, atomic_write_json

VALIDATION_SEED = 2_000_003
SELECTED = "selected"


def _candidates(run_path: Path, count: int) -> list[tuple[float, float, float, Path]]:
    """(train-eval SR, -CR, return, checkpoint) of the top ``count`` evaluated checkpoints."""
    metrics = run_path / "metrics.csv"
    if not metrics.is_file():
        raise UavflowError(f"{run_path} has no metrics.csv: nothing to select from")
    ranked = []
    with metrics.open(newline="") as fh:
        for row in csv.DictReader(fh):
            if not row.get("eval_success_rate"):
                continue
            ckpt = run_path / "checkpoints" / f"step_{int(row['env_steps']):010d}.pt"
            if ckpt.is_file():
                ranked.append((float(row["eval_success_rate"]), -float(row["eval_crash_rate"]),
                               float(row["eval_return_mean"]), ckpt))
    ranked.sort(key=lambda c: c[:3], reverse=True)
    return ranked[:count]


def select_checkpoint(run_dir: str | os.PathLike[str], candidates: int = 16,
                      episodes: int = 500, seed: int = VALIDATION_SEED,
                      num_envs: int = DEFAULT_ENVS, progress: Any = None) -> dict[str, Any]:
    """Re-evaluate the top ``candidates`` checkpoints (and ``last``) on ``episodes``
    validation episodes, copy the winner to ``checkpoints/selected.pt`` and write
    ``checkpoints/selected.json``; returns that document.

    The winner has the highest validation success rate; ties go to the lower crash rate,
    then the higher mean return, then the later checkpoint. ``progress(i, n)`` is called
    after each candidate.
    """
    if candidates < 1 or episodes < 1:
        raise UavflowError("candidates and episodes must be >= 1")
    run = open_run(run_dir)
    t = run.config.training
    # Sub-env seeds are [seed, seed + num_envs): two sets share episodes iff these overlap.
    def overlaps(other: int, width: int) -> bool:
        return max(seed, other) < min(seed + num_envs, other + width)

    if overlaps(0, DEFAULT_ENVS):
        raise UavflowError(f"validation seed {seed} shares sub-env seeds with the test "
                           f"episodes of uavflow eval (seed 0); validate on others")
    if overlaps(t.eval_seed, t.eval_envs):
        raise UavflowError(f"validation seed {seed} overlaps the training-time evaluations "
                           f"(seed {t.eval_seed}, {t.eval_envs} sub-envs)")
    # A run on a city family validates on its validation layouts (its test is the test ones).
    split = "val" if run.config.eval_flow.family is not None else None
    pool = [c[3] for c in _candidates(run.path, candidates)]
    last = run.path / "checkpoints" / "last.pt"
    if last.is_file():
        pool.append(last)
    if not pool:
        raise UavflowError(f"run {run.run_id} has no evaluated step checkpoints and no last.pt")
    rows = []
    for i, ckpt in enumerate(pool):
        res = evaluate_run(run.path, ckpt, episodes=episodes, seed=seed, num_envs=num_envs,
                           split=split)
        rates, ret = res.summary["rates"], res.summary["return"]["mean"]
        rows.append({"checkpoint": ckpt.stem, "success": rates["success"]["rate"],
                     "success_low": rates["success"]["low"],
                     "success_high": rates["success"]["high"],
                     "crash": rates["crash"]["rate"], "return": ret,
                     "env_steps": _steps(ckpt)})
        if progress is not None:
            progress(i + 1, len(pool))
    # Later checkpoints first so that, on a full tie, the later one wins.
    order = sorted(range(len(rows)), key=lambda k: rows[k]["env_steps"], reverse=True)
    win = max(order, key=lambda k: (rows[k]["success"], -rows[k]["crash"], rows[k]["return"]))
    chosen = pool[win]
    target = run.path / "checkpoints" / f"{SELECTED}.pt"
    with atomic_path(target) as tmp:
        shutil.copyfile(chosen, tmp)
    doc = {"run": run.run_id, "selected": rows[win]["checkpoint"],
           "selected_path": str(target), "episodes": episodes, "seed": seed,
           "num_envs": num_envs, "candidates": rows,
           "created": datetime.now(UTC).isoformat(timespec="seconds")}
    atomic_write_json(run.path / "checkpoints" / f"{SELECTED}.json", doc)
    return doc


def _steps(ckpt: Path) -> int:
    if ckpt.stem.startswith("step_"):
        return int(ckpt.stem[5:])
    from uavflow.runs.checkpoint import load_checkpoint

    return int(load_checkpoint(ckpt)["env_steps"])
