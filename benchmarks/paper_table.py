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
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

ALGOS = ("ppo-lstm", "ppo", "td3")
LABELS = {"ppo-lstm": "PPO+LSTM", "ppo": "PPO", "td3": "TD3"}
#: The paper's table: (SR %, CR %).
PAPER = {"ppo-lstm": (98.7, 0.1), "ppo": (75.6, 18.6), "td3": (77.4, 14.5)}
#: Env steps per run: < 20 min each on this machine when shared (PPO ~7-13k steps/s, TD3 ~275).
BUDGET = {"ppo-lstm": 8_000_000, "ppo": 8_000_000, "td3": 250_000}
EPISODES, EVAL_SEED, EVAL_ENVS = 1000, 0, 100
#: ``uavflow select``: the top 16 checkpoints by training-time score (and last), each
#: re-flown on 500 validation episodes (seed 2000003), never on the test episodes above.
SELECT_CANDIDATES, SELECT_EPISODES = 16, 500
RESULTS = Path("benchmarks/results")


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True).stdout.strip()
        # Results and figures being rewritten do not make the code dirty.
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                ".", ":!benchmarks/results", ":!docs/figures"],
                               capture_output=True, text=True, check=True).stdout.strip()
        return out + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> str:
    import os

    return f"{platform.node()}, {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}"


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


def held_out_eval(run_dir: Path, checkpoint: str) -> dict[str, Any]:
    """The run's 1000-episode held-out test of ``checkpoint`` (computed once, then reused)."""
    from uavflow.evaluate import evaluate_run, load_result, write_result

    name = f"paper_table-{checkpoint}-n{EPISODES}-s{EVAL_SEED}"
    path = run_dir / "eval" / f"{name}.json"
    ckpt = run_dir / "checkpoints" / f"{checkpoint}.pt"
    if not path.is_file() or path.stat().st_mtime_ns < ckpt.stat().st_mtime_ns:  # resumed
        result = evaluate_run(run_dir, checkpoint, episodes=EPISODES, seed=EVAL_SEED,
                              num_envs=EVAL_ENVS)
        write_result(result, run_dir / "eval", name)
    return load_result(path)


def selected(run_dir: Path) -> bool:
    """``checkpoints/selected.pt`` chosen on validation episodes (``uavflow select``), made
    again when the run has moved on since; False when the run has no step checkpoints."""
    from uavflow.errors import UavflowError
    from uavflow.evaluate import select_checkpoint

    sel, last = run_dir / "checkpoints" / "selected.pt", run_dir / "checkpoints" / "last.pt"
    if sel.is_file() and sel.with_suffix(".json").is_file() and (
            not last.is_file() or sel.stat().st_mtime_ns >= last.stat().st_mtime_ns):
        return True
    try:
        select_checkpoint(run_dir, SELECT_CANDIDATES, SELECT_EPISODES, num_envs=EVAL_ENVS)
    except UavflowError as exc:
        print(f"{run_dir}: no selection ({exc})", file=sys.stderr)
        return False
    return True


def baseline_evals(out_dir: Path) -> dict[str, dict[str, Any]]:
    """Straight-line and planner baselines on the same held-out episodes (cached)."""
    from uavflow.evaluate import evaluate_baseline, load_result, write_result

    docs = {}
    for name in ("straight", "planner"):
        path = out_dir / f"{name}-n{EPISODES}-s{EVAL_SEED}.json"
        if not path.is_file():
            write_result(evaluate_baseline(name, episodes=EPISODES, seed=EVAL_SEED,
                                           num_envs=EVAL_ENVS), out_dir, path.stem)
        docs[name] = load_result(path)
    return docs


def find_runs(paths: list[Path]) -> list[Path]:
    """Run directories (holding config.json) at or below the given paths."""
    found: set[Path] = set()
    for p in paths:
        if (p / "config.json").is_file():
            found.add(p)
        else:
            found.update(c.parent for c in p.glob("**/config.json"))
    return sorted(found)


def run_row(run_dir: Path) -> dict[str, Any]:
    config = json.loads((run_dir / "config.json").read_text())
    timing = (run_dir / "timing.csv").read_text().splitlines()[1:]
    steps = int(timing[-1].split(",")[1]) if timing else 0
    partial = steps < config["training"]["total_steps"]
    has_best = (run_dir / "checkpoints" / "best.pt").is_file()
    tests = {"best": held_out_eval(run_dir, "best" if has_best else "last")}
    if not partial and selected(run_dir):
        tests["selected"] = held_out_eval(run_dir, "selected")
        tests["selected"]["chosen"] = json.loads(
            (run_dir / "checkpoints" / "selected.json").read_text())["selected"]
    facts = run_dir / "facts.json"
    commit = json.loads(facts.read_text()).get("git_commit") or "?" if facts.is_file() else "?"
    head = tests.get("selected", tests["best"])
    return {"run": run_dir, "algo": config["algo"], "seed": config["seed"], "steps": steps,
            "partial": partial, "train_s": sum(float(r.split(",")[2]) for r in timing),
            "checkpoint": head["pilot"]["checkpoint"], "flow": head["flow"]["sha256"],
            "success": head["summary"]["rates"]["success"],
            "crash": head["summary"]["rates"]["crash"],
            "return": head["summary"]["return"]["mean"], "tests": tests,
            "commit": commit[:7] + ("+dirty" if commit.endswith("+dirty") else "")}


def pct(r: dict[str, Any]) -> str:
    return f"{100 * r['rate']:.1f} [{100 * r['low']:.1f}, {100 * r['high']:.1f}]"


def pooled(rows: list[dict[str, Any]], key: str) -> dict[str, Any]:
    """All seeds' episodes as one sample: its rate (= the mean over seeds, equal n) and its
    Wilson interval (episode noise only; the seed spread is shown separately)."""
    from uavflow.evaluate import wilson_interval

    k, n = sum(r[key]["k"] for r in rows), sum(r[key]["n"] for r in rows)
    low, high = wilson_interval(k, n)
    return {"k": k, "n": n, "rate": k / n, "low": low, "high": high}


def write_table(rows: list[dict[str, Any]], baselines: dict[str, dict[str, Any]], out: Path,
                figure: Path | None, commands: list[str]) -> str:
    lines = [
        "# The paper's table, reproduced", "",
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC; commit `{git_commit()}`; machine: {machine()}"
        " (shared by several users, so times are noisy).", "",
        f"Test: {EPISODES} episodes on the built-in held-out flow record, eval seed "
        f"{EVAL_SEED}, {EVAL_ENVS} sub-envs, deterministic (mean) actions. All policies and "
        "baselines fly the same test episodes. Intervals: Wilson 95%. Checkpoint: `selected` "
        f"(`uavflow select`: the {SELECT_CANDIDATES} checkpoints with the best 100-episode "
        f"training-time scores, eval seed 1000003, plus `last`, re-flown on {SELECT_EPISODES} "
        "validation episodes, seed 2000003; the winner is tested). Three disjoint episode sets, "
        "so the choice never sees the test. `best` (the top training-time score alone) is "
        "shown beside it per run: on a plateau the maximum of ~300 noisy 100-episode scores is "
        "mostly luck.", "",
        "## Mean over seeds", "",
        "| agent | seeds | env steps / seed | SR % (ours) | CR % (ours) | SR % (paper) "
        "| CR % (paper) | SR per seed (0 / 1 / ...) | CR per seed |",
        "|---|---:|---:|---|---|---:|---:|---|---|",
    ]
    for algo in ALGOS:
        mine = sorted((r for r in rows if r["algo"] == algo), key=lambda r: r["seed"])
        if not mine:
            lines.append(f"| {LABELS[algo]} | 0 | - | not run | not run | {PAPER[algo][0]} | "
                         f"{PAPER[algo][1]} | | |")
            continue
        steps = sorted({r["steps"] for r in mine})
        sr, cr = pooled(mine, "success"), pooled(mine, "crash")
        per_seed = {key: " / ".join(f"{100 * r[key]['rate']:.1f}" for r in mine)
                    for key in ("success", "crash")}
        lines.append(
            f"| {LABELS[algo]} | {len(mine)} | {', '.join(f'{s:,}' for s in steps)} | {pct(sr)} "
            f"| {pct(cr)} | {PAPER[algo][0]} | {PAPER[algo][1]} | "
            f"{per_seed['success']} | {per_seed['crash']} |")
    for name, doc in baselines.items():
        rates = doc["summary"]["rates"]
        lines.append(f"| baseline: {name} | - | - | {pct(rates['success'])} | "
                     f"{pct(rates['crash'])} | - | - | | |")
    lines += ["", "Mean over seeds = the pooled rate of all seeds' episodes (equal episode "
              "counts); its interval counts episode noise only.", "",
              "## Runs", "",
              "| agent | seed | env steps | train time (s) | checkpoint | SR % | CR % "
              "| mean return | run | trained at |", "|---|---:|---:|---:|---|---|---|---:|---|---|"]
    for r in sorted(rows, key=lambda r: (ALGOS.index(r["algo"]), r["seed"])):
        partial = " (partial: still training or stopped)" if r["partial"] else ""
        for name, doc in r["tests"].items():
            rates = doc["summary"]["rates"]
            which = (f"selected = `{doc['chosen']}`" if name == "selected"
                     else doc["pilot"]["checkpoint"])
            lines.append(f"| {LABELS[r['algo']]} | {r['seed']} | {r['steps']:,}{partial} "
                         f"| {r['train_s']:.0f} | {which} | {pct(rates['success'])} "
                         f"| {pct(rates['crash'])} | {doc['summary']['return']['mean']:.2f} "
                         f"| `{r['run']}` | `{r['commit']}` |")
    if len({r["flow"] for r in rows}) > 1:
        lines += ["", "**Warning:** the runs were evaluated on different flow records."]
    if figure is not None:
        lines += ["", f"Learning curves (uavflow compare): ![learning curves]({figure.name})"]
    lines += ["", "## Commands", "", "```", *commands, "```", ""]
    text = "\n".join(lines)
    from uavflow.io import atomic_write_text

    atomic_write_text(out, text)
    return text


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
    rows = [run_row(r) for r in runs]
    baselines = baseline_evals(args.runs_dir / "baselines")
    figure = None
    if not args.no_figure:
        from uavflow.evaluate import compare_runs

        (fig, _csv), _ = compare_runs(runs, args.runs_dir / "compare")
        figure = args.out.with_name("paper_table_curves.png")
        from uavflow.io import atomic_write_bytes

        atomic_write_bytes(figure, Path(fig.path).read_bytes())
    commands = sorted({" ".join(session["argv"]) for r in runs if (r / "facts.json").is_file()
                       for session in json.loads((r / "facts.json").read_text())["sessions"]})
    commands.append(" ".join([".venv/bin/python", *sys.argv]))
    print(write_table(rows, baselines, args.out, figure, commands))


if __name__ == "__main__":
    main()
