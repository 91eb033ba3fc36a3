"""The table a paper prints, generated from run directories: ``uavflow sweep report``.

The one home of the results-table logic (``benchmarks/paper_table.py`` only reads its JSON). For
every run: its checkpoint is chosen by :func:`uavflow.evaluate.select_checkpoint` on
validation episodes (seed 2000003), then that checkpoint and ``best`` are tested on the
disjoint test episodes (default 1000 on the run's held-out record, seed 0, 100 sub-envs,
mean actions), the baselines (straight, planner) fly the same episodes, and per cell (algo,
overrides) the seeds' test episodes are pooled into one rate with its Wilson 95% interval,
beside the per-seed rates. Every evaluation is cached in the run's ``eval/`` folder (made
again when the run moved on since), so a report over finished runs is quick to remake.

Its parts, one module each: :mod:`~uavflow.sweeps.report.runs` (a run's tests and line),
:mod:`~uavflow.sweeps.report.baselines`, :mod:`~uavflow.sweeps.report.analyses` (failures
and the optimal reference per cell), :mod:`~uavflow.sweeps.report.tables` (pooling, the
comparisons and the markdown) and :mod:`~uavflow.sweeps.report.sweep` (a sweep's report).
"""

from uavflow.sweeps.report.runs import (
    ALGOS,
    DROP_WINDOW,
    LABELS,
    REACH,
    SELECT_CANDIDATES,
    SELECT_EPISODES,
    TEST_EPISODES,
    EvalPlan,
    first_reach,
    late_drop,
    run_row,
    trained,
)
from uavflow.sweeps.report.sweep import SweepReport, find_sweep, sweep_report
from uavflow.sweeps.report.tables import (
    Cell,
    cells_json,
    comparisons,
    comparisons_table,
    git_commit,
    main_table,
    markdown,
    pct,
    pooled,
    reading,
    run_path,
    runs_table,
)

__all__ = [
    "ALGOS", "DROP_WINDOW", "LABELS", "REACH", "SELECT_CANDIDATES", "SELECT_EPISODES",
    "TEST_EPISODES", "Cell", "EvalPlan", "SweepReport", "cells_json", "comparisons",
    "comparisons_table", "find_sweep", "first_reach", "git_commit", "late_drop", "main_table",
    "markdown", "pct", "pooled", "reading", "run_path", "run_row", "runs_table", "sweep_report",
    "trained",
]
