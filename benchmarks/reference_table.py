"""Our runs against the optimal reference of their 1000 test episodes, and what is attainable.

Every committed run with a selected checkpoint (``benchmarks/results/**/checkpoints/
selected.pt``: the paper table's runs on our task, and the paper's-task runs of issue 13)
flies that checkpoint on the same 1000 test episodes again (built-in held-out record, seed 0,
100 sub-envs: the tables' test; checked to be the same draws for every run).
``uavflow.reference.episodes.reference_summary`` (pilot-free: the same bounds for every
agent; the env presets differ only in sensors and reward, so they share one reference) splits
each paper-table run's failures by class and gives T_RL / T_upper on its successes. Then every
run's successes are pooled as proofs of feasibility: the episodes that some flight is known to
solve bound from below the SR attainable on them. The reference is read from the cache that
``benchmarks/bench_reference.py --episodes 1000`` fills (else computed, about 7 min on 2
cores)::

    .venv/bin/python benchmarks/reference_table.py
"""

from __future__ import annotations

import time
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

from uavflow.evaluate import evaluate_run
from uavflow.flow.builtin import default_flow_path
from uavflow.io import atomic_write_text
from uavflow.reference.episodes import (
    class_counts,
    episode_reference,
    proven_classes,
    reference_summary,
)
from uavflow.reference.trajopt import Episodes

RESULTS = Path(__file__).resolve().parent / "results"
PAPER_TABLE = RESULTS / "paper_table_runs"


def experiment(run: Path) -> str:
    """The committed experiment a run belongs to (its first folder under results/)."""
    return run.relative_to(RESULTS).parts[0]


def main() -> None:
    torch.set_num_threads(1)
    runs = sorted(p.parent.parent for p in RESULTS.glob("**/checkpoints/selected.pt"))
    lines = [
        "# Our runs against the optimal reference", "",
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC. Each run's selected checkpoint re-flown on "
        "its 1000 test episodes (built-in held-out record, seed 0, 100 sub-envs), against the "
        "pilot-free reference of those episodes (`uavflow.reference`: straight, planner and "
        "level-set guesses, 100 Adam iterations; the same bounds for every agent; "
        "`benchmarks/results/reference_1000.md`). Command: `.venv/bin/python "
        "benchmarks/reference_table.py`.", "",
        "## The paper-table runs (our task, `default` env preset)", "",
        "| agent | run | successes / 1000 | episodes feasible / infeasible / undecided "
        "(reference) | failures on feasible / infeasible / undecided | T_RL / T_upper median "
        "| mean | n |", "|---|---|---:|---|---|---:|---:|---:|"]
    outcomes: dict[str, list[np.ndarray]] = {}
    ref: dict[str, np.ndarray] | None = None
    first: Episodes | None = None
    t0 = time.perf_counter()
    for run in runs:
        res = evaluate_run(run, "selected", episodes=1000, seed=0, num_envs=100,
                           flow=default_flow_path("heldout"))
        ep = Episodes.from_table(res.table)
        if first is None:
            first, ref = ep, episode_reference(res, pilot_guess=False)[0]
        elif not all(np.array_equal(getattr(ep, k), getattr(first, k))
                     for k in ("start", "target", "heading", "frame")):
            raise SystemExit(f"{run} flew other test episodes than {runs[0]}")
        outcomes.setdefault(experiment(run), []).append(np.asarray(res.table["outcome"], str))
        if run.is_relative_to(PAPER_TABLE):
            s = reference_summary(res, pilot_guess=False)
            k = int((res.table["outcome"] == "success").sum())
            rc, fc, t = s["reference_classes"], s["failures_by_class"], s["t_rl_over_t_upper"]
            lines.append(
                f"| {run.parent.name} | `{run.name}` | {k} | {rc['feasible']} / "
                f"{rc['infeasible']} / {rc['undecided']} | {fc['feasible']} / "
                f"{fc['infeasible']} / {fc['undecided']} | {t['median']:.3f} | "
                f"{t['mean']:.3f} | {t['n']} |")
            print(lines[-1], flush=True)
    assert ref is not None
    rc = class_counts(ref["class"])
    lines += [
        "", "## What is attainable: every run's successes as proofs", "",
        f"{len(runs)} runs' selected checkpoints on the same 1000 test episodes (re-flown in "
        f"{time.perf_counter() - t0:.0f} s). A success is a flight that reaches the target in "
        "the deterministic env, so it proves its episode feasible; the reference alone proves "
        f"{rc['feasible']} feasible, {rc['infeasible']} infeasible, {rc['undecided']} "
        "undecided.", "",
        "| proofs | runs | feasible | infeasible | undecided | solved by no run |",
        "|---|---:|---:|---:|---:|---:|"]
    every: list[np.ndarray] = []
    for name, outs in outcomes.items():
        every += outs
        c = class_counts(proven_classes(ref, outs))
        none = int(np.sum(~np.any(np.stack(outs) == "success", axis=0)))
        lines.append(f"| reference + `{name}` | {len(outs)} | {c['feasible']} | "
                     f"{c['infeasible']} | {c['undecided']} | {none} |")
    cls = proven_classes(ref, every)
    c = class_counts(cls)
    none = ~np.any(np.stack(every) == "success", axis=0)
    lines.append(f"| reference + all | {len(every)} | **{c['feasible']}** | {c['infeasible']} | "
                 f"**{c['undecided']}** | {int(none.sum())} |")
    left = cls == "undecided"
    lines += ["", f"So an SR of at least {c['feasible'] / 10:.1f} % is known to be attainable on "
              "these test episodes (the paper's PPO+LSTM reports 98.7 % on its own flow), and "
              f"{c['undecided']} stay undecided."]
    if left.any():
        fails = Counter(o for outs in every for o in np.asarray(outs)[left])
        lines[-1] += (" Their level-set lower bounds T_lower (h / U∞): "
                      + ", ".join(f"{x:.2f}" for x in np.sort(ref["t_lower"][left]))
                      + "; how the runs fail on them: "
                      + ", ".join(f"{k} {v}" for k, v in fails.most_common()) + ".")
    lines.append("")
    atomic_write_text(RESULTS / "reference_paper_table.md", "\n".join(lines) + "\n")
    print("\n".join(lines[-12:]))


if __name__ == "__main__":
    main()
