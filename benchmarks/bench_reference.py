"""Time both arrival-time bounds per episode on the built-in held-out record, and count the
episodes certainly feasible, certainly infeasible and undecided.

    .venv/bin/python benchmarks/bench_reference.py --episodes 1000 --threads 2

The episodes are those of ``uavflow eval`` with the same ``--seed`` (default 0) and 100
sub-envs, on the default env preset with the speed cap frozen from the built-in training
record (as every built-in run flies). Prints a markdown table (``--out`` writes it too).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from uavflow.envs.config import EnvConfig
from uavflow.envs.core import EnvCore
from uavflow.evaluate import evaluate_baseline
from uavflow.flow.dataset import open_flow
from uavflow.reference.episodes import (
    CLASSES,
    assemble,
    baseline_guesses,
    cache_path,
    compare,
    lower_bounds,
    store,
)
from uavflow.reference.trajopt import Episodes, upper_bounds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--stride", type=int, default=2)
    ap.add_argument("--run", type=Path, action="append", default=[],
                    help="Also compare this run's selected checkpoint on the same episodes.")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)

    base = evaluate_baseline("straight", episodes=a.episodes, seed=a.seed)
    flow = open_flow(base.meta["flow"]["path"])
    cfg = EnvConfig.model_validate(base.meta["env"])
    ep = Episodes.from_table(base.table)
    horizon = cfg.max_steps * EnvCore(1, flow, cfg).dt

    t0 = time.perf_counter()
    t_lower = lower_bounds(flow, cfg, ep, stride=a.stride, threads=a.threads)
    t_ls = time.perf_counter() - t0
    t0 = time.perf_counter()
    guesses = baseline_guesses(flow, cfg, a.seed, a.episodes, 100, ep)
    t_guess = time.perf_counter() - t0
    t0 = time.perf_counter()
    up = upper_bounds(flow, cfg, ep, guesses, iterations=a.iterations)
    t_opt = time.perf_counter() - t0
    ref = assemble(t_lower, up, horizon)
    cls = ref["class"]
    path = cache_path(base.meta["flow"]["sha256"], cfg, ep, a.stride, a.iterations)
    if path is not None:  # what `uavflow eval --policy optimal` and compare() then read
        store(path, ref)

    n = a.episodes
    fin = np.isfinite(up["t_upper"])
    lines = [
        f"# Reference bounds on the built-in held-out record ({n} episodes, seed {a.seed})",
        "",
        f"flow `{Path(base.meta['flow']['path']).name}` (sha256 "
        f"{base.meta['flow']['sha256'][:12]}), horizon {horizon:.3f}, "
        f"{a.threads} threads, level-set stride {a.stride}, {a.iterations} Adam iterations "
        f"per guess, guesses: straight, planner",
        "",
        "| part | total (s) | per episode (s) |",
        "|---|---|---|",
        f"| lower bound (level set) | {t_ls:.1f} | {t_ls / n:.3f} |",
        f"| guesses (two baselines flown) | {t_guess:.1f} | {t_guess / n:.4f} |",
        f"| upper bound (optimise + replay) | {t_opt:.1f} | {t_opt / n:.3f} |",
        f"| both | {t_ls + t_guess + t_opt:.1f} | {(t_ls + t_guess + t_opt) / n:.3f} |",
        "",
        "| class | episodes | fraction |",
        "|---|---|---|",
        *[f"| {c} | {int(np.sum(cls == c))} | {np.mean(cls == c):.3f} |" for c in CLASSES],
        "",
        f"T_lower: mean {np.mean(t_lower[np.isfinite(t_lower)]):.3f}; T_upper (feasible): "
        f"mean {np.mean(up['t_upper'][fin]):.3f}, median {np.median(up['t_upper'][fin]):.3f}; "
        f"T_upper / T_lower median {np.median(up['t_upper'][fin] / t_lower[fin]):.2f}",
        f"baselines' own SR on these episodes: straight "
        f"{np.mean(base.table['outcome'] == 'success'):.3f}",
    ]
    for run in a.run:
        from uavflow.evaluate import evaluate_run

        res = evaluate_run(run, "selected", base.meta["flow"]["path"], a.episodes, a.seed)
        assert np.array_equal(Episodes.from_table(res.table).start, ep.start)
        c = compare(ref, res.table)
        won = np.mean(res.table["outcome"] == "success")
        r = c["t_rl_over_t_upper"]
        lines += ["", f"run `{run.name}` (selected): SR {won:.3f}; classes with its successes "
                  f"as proof {c['classes']}; failures by class {c['failures_by_class']}; "
                  f"T_RL / T_upper (steps) on {r['n']} successes with a T_upper: mean "
                  f"{r['mean']:.3f}, median {r['median']:.3f}"]
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out:
        a.out.write_text(text)


if __name__ == "__main__":
    main()
