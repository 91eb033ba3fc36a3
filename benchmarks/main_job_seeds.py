"""The README's main job over several seeds: what a fresh machine reproduces, as a range.

For each seed, ``uavflow train --algo ppo-lstm --steps 300000 --seed S`` on the built-in
training record (the main job's command) and ``uavflow eval RUN`` on 1000 held-out episodes
(checkpoint ``best``, seed 0), beside the two baselines on the same episodes; then min,
median and max of SR and CR over seeds, and the wall time of each training run, into
``benchmarks/results/main_job.md``::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/main_job_seeds.py            # seeds 0-4
    .venv/bin/python benchmarks/main_job_seeds.py --seeds 5 6 --steps 300000

Runs go to ``--runs-dir`` (default ``runs/main_job``); a seed whose run already holds the
1000-episode test is not trained again, so the script can be resumed or extended.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import time
from datetime import UTC, datetime
from pathlib import Path

from uavflow.io import atomic_write_json, atomic_write_text

UAVFLOW = str(Path(".venv/bin/uavflow"))
EPISODES = 1000
RESULTS = Path("benchmarks/results")


def sh(*args: str) -> str:
    return subprocess.run(args, check=True, capture_output=True, text=True).stdout.strip()


def one_seed(seed: int, steps: int, runs_dir: Path, heldout: str, train: str
             ) -> dict[str, float]:
    marker = runs_dir / f"seed{seed}.json"
    if marker.is_file():
        return json.loads(marker.read_text())
    t0 = time.perf_counter()
    run = sh(UAVFLOW, "train", "--algo", "ppo-lstm", "--flow", train, "--eval-flow", heldout,
             "--steps", str(steps), "--seed", str(seed), "--runs-dir", str(runs_dir))
    wall = time.perf_counter() - t0
    doc = json.loads(sh(UAVFLOW, "eval", run, "--flow", heldout, "--episodes", str(EPISODES),
                        "--json"))
    rates = doc["summary"]["rates"]
    row = {"seed": seed, "run": run, "train_s": wall, "sr": rates["success"]["rate"],
           "cr": rates["crash"]["rate"], "steps": steps}
    atomic_write_json(marker, row)
    return row


def baseline(name: str, run: str, runs_dir: Path, heldout: str) -> dict[str, float]:
    """A baseline on the run's evaluation env (its frozen speed cap), as the main job flies
    it."""
    path = runs_dir / f"{name}.json"
    if not path.is_file():
        atomic_write_text(path, sh(UAVFLOW, "eval", run, "--policy", name, "--flow", heldout,
                                   "--episodes", str(EPISODES),
                                   "--out", str(runs_dir / "baselines"), "--json"))
    rates = json.loads(path.read_text())["summary"]["rates"]
    return {"sr": rates["success"]["rate"], "cr": rates["crash"]["rate"]}


def spread(values: list[float], scale: float = 100.0, fmt: str = "{:.1f}") -> str:
    lo, mid, hi = min(values), statistics.median(values), max(values)
    return " / ".join(fmt.format(scale * v) for v in (lo, mid, hi))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--runs-dir", type=Path, default=Path("runs/main_job"))
    parser.add_argument("--out", type=Path, default=RESULTS / "main_job.md")
    args = parser.parse_args()
    args.runs_dir.mkdir(parents=True, exist_ok=True)
    train, heldout = sh(UAVFLOW, "flow", "generate", "--cached").splitlines()
    rows = [one_seed(s, args.steps, args.runs_dir, heldout, train) for s in args.seeds]
    base = {name: baseline(name, rows[0]["run"], args.runs_dir, heldout)
            for name in ("straight", "planner")}
    commit = sh("git", "rev-parse", "--short", "HEAD")
    lines = [
        "# The main job over seeds",
        "",
        f"PPO+LSTM, `default` presets, {args.steps:,} env steps on the built-in training "
        f"record, checkpoint `best`, tested on {EPISODES} held-out episodes (seed 0). "
        f"Commit {commit}, {datetime.now(UTC):%Y-%m-%d}, {platform.node()} "
        f"({platform.machine()}).",
        "",
        "Command: `OMP_NUM_THREADS=1 .venv/bin/python benchmarks/main_job_seeds.py "
        f"--seeds {' '.join(map(str, args.seeds))} --steps {args.steps}`",
        "",
        "| seed | SR % | CR % | training wall time (s) |",
        "|---|---|---|---|",
        *(f"| {r['seed']} | {100 * r['sr']:.1f} | {100 * r['cr']:.1f} | {r['train_s']:.0f} |"
          for r in rows),
        "",
        f"min / median / max over {len(rows)} seeds: SR {spread([r['sr'] for r in rows])} %, "
        f"CR {spread([r['cr'] for r in rows])} %, training "
        f"{spread([r['train_s'] for r in rows], 1.0, '{:.0f}')} s.",
        "",
        f"Baselines on the same episodes: straight SR {100 * base['straight']['sr']:.1f} %, "
        f"CR {100 * base['straight']['cr']:.1f} %; planner SR "
        f"{100 * base['planner']['sr']:.1f} %, CR {100 * base['planner']['cr']:.1f} %.",
        "",
    ]
    atomic_write_text(args.out, "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
