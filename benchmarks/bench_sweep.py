"""A sweep on the embedded Ray against the same trials one after another with ``uavflow train``.

The same ``--trials`` runs (one algo, seeds 0, 1, ...; same budget and overrides) are trained
twice: as one ``uavflow sweep run`` on the embedded Ray (``--num-cpus``, default all cores)
and as ``uavflow train`` commands one after another. Reported: both wall times and their
ratio, and the sweep's overhead per trial: the CPU-slot time that went to anything but
training, ``(wall x slots - sum of the trials' training seconds) / trials`` (Ray start, trial
actors, imports, flow loading, evaluations at the end), beside the same per command for the
sequential runs. The two sets of runs must have identical ``metrics.csv`` (checked), so the
comparison is of the same work. Figures only: nothing here passes or fails on time::

    .venv/bin/python benchmarks/bench_sweep.py                       # 4 x ppo 300k steps
    .venv/bin/python benchmarks/bench_sweep.py --steps 2560 --set agent.num_envs=8 \\
        --set agent.minibatch_size=160 --out /tmp/sweep.md              # a quick check
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

RESULTS = Path("benchmarks/results")
UAVFLOW = Path(sys.executable).parent / "uavflow"


def train_seconds(run_dir: Path) -> float:
    """Seconds the run spent in its training iterations (timing.csv)."""
    with open(run_dir / "timing.csv", newline="") as fh:
        return sum(float(r["seconds"]) for r in csv.DictReader(fh))


def _parse_set(item: str) -> tuple[str, Any]:
    key, _, raw = item.partition("=")
    try:
        return key, json.loads(raw)
    except json.JSONDecodeError:
        return key, raw


def run(cmd: list[str]) -> float:
    """Wall seconds of a command that must succeed."""
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode:
        sys.exit(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr[-2000:]}")
    return time.perf_counter() - t0


#: Starts and stops the embedded Ray as ``uavflow sweep run`` does, timing each part.
RAY_ALONE = """
import json, sys, time
t0 = time.perf_counter()
from uavflow.sweeps.ray_backend import ray_session
t1 = time.perf_counter()
with ray_session(num_cpus=int(sys.argv[1])):
    t2 = time.perf_counter()
t3 = time.perf_counter()
print(json.dumps({"import": t1 - t0, "start": t2 - t1, "stop": t3 - t2}))
"""


def ray_alone(num_cpus: int) -> dict[str, float]:
    """Wall seconds to import, start and stop the embedded Ray, in a fresh process."""
    r = subprocess.run([sys.executable, "-c", RAY_ALONE, str(num_cpus)], capture_output=True,
                       text=True, env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"})
    if r.returncode:
        sys.exit(f"starting Ray alone failed: {r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="ppo", choices=("ppo-lstm", "ppo", "td3"))
    parser.add_argument("--trials", type=int, default=4, help="seeds 0 .. trials-1")
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--set", dest="sets", action="append", default=[],
                        help="run override key.sub=value for every trial")
    parser.add_argument("--num-cpus", type=int, default=os.cpu_count() or 1,
                        help="CPUs of the embedded Ray (trials at a time, one CPU each)")
    parser.add_argument("--work", type=Path, default=None,
                        help="folder for the runs (default: a temporary one, removed)")
    parser.add_argument("--out", type=Path, default=RESULTS / "sweep.md")
    args = parser.parse_args()

    work = args.work or Path(tempfile.mkdtemp(prefix="bench_sweep-"))
    try:
        seeds = list(range(args.trials))
        spec = {"name": "bench", "algos": [args.algo], "seeds": seeds, "steps": args.steps,
                "overrides": dict(_parse_set(s) for s in args.sets),
                "resources": {"cpus": 1, "torch_threads": 1}}
        spec_path = work / "bench.json"
        work.mkdir(parents=True, exist_ok=True)
        spec_path.write_text(json.dumps(spec, indent=1))
        # Sequential first: it also generates the built-in flow into the cache if needed.
        seq_walls, seq_runs = [], []
        for seed in seeds:
            runs_dir = work / "sequential" / f"s{seed}"
            seq_walls.append(run([str(UAVFLOW), "train", "--algo", args.algo, "--seed",
                                  str(seed), "--steps", str(args.steps), "--runs-dir",
                                  str(runs_dir), "--quiet",
                                  *(f"--set={s}" for s in args.sets)]))
            (run_dir,) = runs_dir.iterdir()
            seq_runs.append(run_dir)
        sweep_wall = run([str(UAVFLOW), "sweep", "run", str(spec_path), "--sweeps-dir",
                          str(work / "sweeps"), "--num-cpus", str(args.num_cpus), "--quiet"])
        sweep_runs = [work / "sweeps" / "bench" / f"{args.algo}-s{s}" for s in seeds]
        same = all((a / "metrics.csv").read_text() == (b / "metrics.csv").read_text()
                   for a, b in zip(seq_runs, sweep_runs, strict=True))
        if not same:
            sys.exit("the sweep's runs differ from the sequential ones: not the same work")
        ray_fixed = ray_alone(args.num_cpus)
        seq_train = [train_seconds(r) for r in seq_runs]
        sweep_train = [train_seconds(r) for r in sweep_runs]
        slots = min(args.num_cpus, args.trials)
        seq_total = sum(seq_walls)
        table = {
            "trials": args.trials, "algo": args.algo, "steps": args.steps,
            "sets": args.sets, "num_cpus": args.num_cpus,
            "sequential_wall_s": seq_total, "sweep_wall_s": sweep_wall,
            "ratio": seq_total / sweep_wall,
            "sequential_overhead_per_trial_s": (seq_total - sum(seq_train)) / args.trials,
            "sweep_overhead_per_trial_s": (sweep_wall * slots - sum(sweep_train))
            / args.trials,
            "sequential_train_s": seq_train, "sweep_train_s": sweep_train,
            "ray_alone_s": ray_fixed,
            "ray_fixed_per_trial_s": sum(ray_fixed.values()) * slots / args.trials,
        }
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    text = report(table)
    from uavflow.io import atomic_write_json, atomic_write_text

    atomic_write_text(args.out, text)
    atomic_write_json(args.out.with_suffix(".json"), table)
    print(text)


def report(t: dict[str, Any]) -> str:
    sets = ", ".join(f"`{s}`" for s in t["sets"]) or "none"
    return "\n".join([
        "# A sweep on the embedded Ray vs uavflow train one run after another", "",
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC; machine: {platform.node()}, "
        f"{os.cpu_count()} CPUs; one run each (times are noisy on a shared machine).", "",
        f"{t['trials']} x {t['algo']}, {t['steps']:,} env steps, seeds 0-{t['trials'] - 1}, "
        f"overrides: {sets}; the sweep on {t['num_cpus']} Ray CPUs (one per trial), the "
        f"sequential runs as `uavflow train --quiet`. Both produce identical metrics.csv.", "",
        "| | wall time (s) | training time, sum over trials (s) | overhead per trial (s) |",
        "|---|---:|---:|---:|",
        f"| one after another | {t['sequential_wall_s']:.1f} | {sum(t['sequential_train_s']):.1f}"
        f" | {t['sequential_overhead_per_trial_s']:.1f} |",
        f"| sweep | {t['sweep_wall_s']:.1f} | {sum(t['sweep_train_s']):.1f} "
        f"| {t['sweep_overhead_per_trial_s']:.1f} |", "",
        f"Wall-time ratio (one after another / sweep): **{t['ratio']:.2f}**.", "",
        "Overhead per trial = (wall time x trials at a time - training time) / trials: the "
        "time of a CPU slot that went to anything but training iterations.", "",
        *([f"Of the sweep's overhead, Ray's own fixed cost (measured alone in the same run: "
           f"import {t['ray_alone_s']['import']:.1f} s, start {t['ray_alone_s']['start']:.1f} s,"
           f" stop {t['ray_alone_s']['stop']:.1f} s, once per sweep) is "
           f"{t['ray_fixed_per_trial_s']:.1f} s per trial; beyond `uavflow train`'s own "
           f"start-up the sweep adds "
           f"{t['sweep_overhead_per_trial_s'] - t['sequential_overhead_per_trial_s']:.1f} s per "
           f"trial.", ""] if "ray_alone_s" in t else [])])


if __name__ == "__main__":
    main()
