"""The paper-table runs (our task) against the optimal reference of their 1000 test episodes.

Each run in ``benchmarks/results/paper_table_runs/`` flies its selected checkpoint on its test
episodes again (built-in held-out record, seed 0, 100 sub-envs: the paper table's test), and
``uavflow.reference.episodes.reference_summary`` (pilot-free: the same bounds for every agent)
splits its failures by class and gives T_RL / T_upper on its successes. The reference is read
from the cache that ``benchmarks/bench_reference.py --episodes 1000`` fills (else computed,
about 7 min on 2 cores)::

    .venv/bin/python benchmarks/reference_table.py
"""

from __future__ import annotations

import glob
from datetime import UTC, datetime
from pathlib import Path

import torch

from uavflow.evaluate import evaluate_run
from uavflow.flow.builtin import default_flow_path
from uavflow.io import atomic_write_text
from uavflow.reference.episodes import reference_summary

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> None:
    torch.set_num_threads(1)
    lines = [
        "# The paper-table runs (our task) against the optimal reference", "",
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC. Each run's selected checkpoint re-flown on "
        "its 1000 test episodes (built-in held-out record, seed 0, 100 sub-envs), against the "
        "pilot-free reference of those episodes (`uavflow.reference`: straight, planner and "
        "level-set guesses, 100 Adam iterations; the same bounds for every agent; "
        "`benchmarks/results/reference_1000.md`). Command: `.venv/bin/python "
        "benchmarks/reference_table.py`.", "",
        "| agent | run | successes / 1000 | episodes feasible / infeasible / undecided "
        "(reference) | failures on feasible / infeasible / undecided | T_RL / T_upper median "
        "| mean | n |", "|---|---|---:|---|---|---:|---:|---:|"]
    for algo in ("ppo-lstm", "ppo", "td3"):
        for run in sorted(glob.glob(str(RESULTS / "paper_table_runs" / algo / "*"))):
            res = evaluate_run(run, "selected", episodes=1000, seed=0, num_envs=100,
                               flow=default_flow_path("heldout"))
            s = reference_summary(res, pilot_guess=False)
            k = int((res.table["outcome"] == "success").sum())
            rc, fc, t = s["reference_classes"], s["failures_by_class"], s["t_rl_over_t_upper"]
            lines.append(
                f"| {algo} | `{Path(run).name}` | {k} | {rc['feasible']} / {rc['infeasible']} "
                f"/ {rc['undecided']} | {fc['feasible']} / {fc['infeasible']} / "
                f"{fc['undecided']} | {t['median']:.3f} | {t['mean']:.3f} | {t['n']} |")
            print(lines[-1], flush=True)
    atomic_write_text(RESULTS / "reference_paper_table.md", "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
