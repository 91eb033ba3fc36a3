"""The paper's results table, reproduced: PPO+LSTM, PPO and TD3 (default presets) over seeds.

Each (agent, seed) trains with its ``default`` agent preset on the built-in training flow
(default env preset); ``uavflow select`` chooses its checkpoint on validation episodes; that
checkpoint and ``best`` are tested with ``uavflow eval`` semantics on 1000 held-out episodes
(built-in held-out flow, eval seed 0, 100 sub-envs: every policy flies the same episodes), and
the baselines (straight, planner) fly the same episodes. The table puts our SR/CR with Wilson
95% intervals beside the paper's; the learning curves come from ``uavflow compare``.

The benchmark runs in parts; every part leaves its run directories under ``--runs-dir``, and
any call (or ``--collect`` alone) aggregates everything found there::

    .venv/bin/python benchmarks/paper_table.py --algo ppo-lstm --seeds 0        # one part
    .venv/bin/python benchmarks/paper_table.py --algo td3 --seeds 0 1 2 --steps 300000
    .venv/bin/python benchmarks/paper_table.py --collect runs/paper_table      # table only

Default budgets (``--steps``) keep each training run under 20 minutes on the 2-core machine
at the throughputs of ``benchmarks/results/train.md``.

The table logic lives in :mod:`uavflow.sweeps.report` (``uavflow sweep report`` makes the same
table for any sweep); this script trains the runs one after another and writes the table as
"our task, beyond the paper" below :data:`MARKER` in ``paper_table.md``, whose lead (the
paper's task, from the issue-13 sweeps' reports) above the marker it keeps as it is. The
same experiment as one sweep on Ray::

    uavflow sweep run examples/sweeps/paper_table.yaml && uavflow sweep report paper_table
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from uavflow.sweeps.report import (
    ALGOS,
    LABELS,
    SELECT_CANDIDATES,
    SELECT_EPISODES,
    TEST_ENVS,
    TEST_EPISODES,
    TEST_SEED,
    Cell,
    EvalPlan,
    baseline_results,
    commands_of,
    curves,
    markdown,
    run_row,
    trained,
)

__all__ = ["ALGOS", "BUDGET", "LABELS", "find_runs", "main", "train"]

#: Env steps per run: < 20 min each on this machine when shared (PPO ~7-13k steps/s, TD3 ~275).
BUDGET = {"ppo-lstm": 8_000_000, "ppo": 8_000_000, "td3": 250_000}
#: Test episodes, checkpoint choice, and the name of the cached tests in each run's eval/.
PLAN = EvalPlan(TEST_EPISODES, TEST_SEED, TEST_ENVS, SELECT_CANDIDATES, SELECT_EPISODES,
                prefix="paper_table")
RESULTS = Path("benchmarks/results")


#: Everything above this line of paper_table.md is kept as it is (the paper's task).
MARKER = "<!-- our task: written by benchmarks/paper_table.py from here on -->"


def train(algo: str, seed: int, steps: int, runs_dir: Path, sets: list[str]) -> Path:
    """One training run with the agent's default preset (``uavflow train`` as a library)."""
    from uavflow.runs import apply_sets, prepare, start_run

    spec = apply_sets({"algo": algo, "seed": seed, "training": {"total_steps": steps}}, sets)
    argv = [".venv/bin/python", "benchmarks/paper_table.py", "--algo", algo, "--seeds", str(seed),
            "--steps", str(steps), *(f"--set={s}" for s in sets)]
    trainer = start_run(prepare(spec), runs_dir / algo, argv)
    t0 = time.perf_counter()
    result = trainer.run()
    print(f"{algo} seed {seed}: {result.status}, {result.env_steps:,} steps in "
          f"{time.perf_counter() - t0:.0f} s -> {result.run_dir}", flush=True)
    return Path(result.run_dir)


def find_runs(paths: list[Path]) -> list[Path]:
    """Run directories (holding config.json) at or below the given paths."""
    found: set[Path] = set()
    for p in paths:
        if (p / "config.json").is_file():
            found.add(p)
        else:
            found.update(c.parent for c in p.glob("**/config.json"))
    return sorted(r for r in found if trained(r))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", nargs="*", choices=ALGOS, default=[],
                        help="agents to train now (none: only aggregate)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--steps", type=int, help="env steps per run (default: per agent, "
                        + ", ".join(f"{a} {s:,}" for a, s in BUDGET.items()) + ")")
    parser.add_argument("--set", dest="sets", action="append", default=[],
                        help="extra run override key.sub=value (the table then is not the "
                             "default preset's; say so)")
    parser.add_argument("--runs-dir", type=Path, default=Path("runs/paper_table"))
    parser.add_argument("--collect", nargs="*", type=Path, default=None,
                        help="aggregate these run dirs (or folders of runs) instead of "
                             "--runs-dir")
    parser.add_argument("--out", type=Path, default=RESULTS / "paper_table.md")
    parser.add_argument("--no-figure", action="store_true")
    args = parser.parse_args()

    import torch

    torch.set_num_threads(1)
    for algo in args.algo:
        for seed in args.seeds:
            train(algo, seed, args.steps or BUDGET[algo], args.runs_dir, args.sets)
    runs = find_runs(args.collect if args.collect else [args.runs_dir])
    if not runs:
        sys.exit(f"no run directories under {args.collect or args.runs_dir}")
    rows = [run_row(r, PLAN) for r in runs]
    cells = [Cell(LABELS[a], a, [r for r in rows if r["algo"] == a]) for a in ALGOS]
    baselines = baseline_results(runs, args.runs_dir / "baselines", PLAN)
    figure = None
    if not args.no_figure:
        figure = curves(runs, args.runs_dir / "compare",
                        args.out.with_name("paper_table_curves.png"), PLAN)
    commands = commands_of(runs, [" ".join([".venv/bin/python", *sys.argv])])
    text = markdown("Our task, beyond the paper: the `default` env preset (with motion "
                    "sensors)", PLAN, cells, baselines, figure, commands,
                    "the built-in held-out flow record")
    from uavflow.io import atomic_write_text

    # The file leads with the paper's task (the sweeps' reports, written by hand above the
    # marker); this script owns what follows it.
    lead = ""
    if args.out.is_file():
        old = args.out.read_text()
        if MARKER in old:
            lead = old[:old.index(MARKER)]
    atomic_write_text(args.out, lead + MARKER + "\n\n" + text)
    print(text)


if __name__ == "__main__":
    main()
