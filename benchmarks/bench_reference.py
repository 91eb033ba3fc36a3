"""Time both arrival-time bounds per episode on the built-in held-out record, and count the
episodes certainly feasible, certainly infeasible and undecided.

    .venv/bin/python benchmarks/bench_reference.py --episodes 1000 --threads 2

The episodes are those of ``uavflow eval`` with the same ``--seed`` (default 0) and 100
sub-envs, on the default env preset with the speed cap frozen from the built-in training
record (as every built-in run flies). The reference is written to the cache that
``uavflow eval --reference`` / ``--policy optimal`` read. With ``--run`` each run's
``selected`` checkpoint is flown on the same episodes and its flights are added as one more
guess (:func:`uavflow.reference.episodes.with_pilot`, timed apart). Prints a markdown table
(``--out`` writes it too).
"""

from __future__ import annotations

import argparse
import dataclasses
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
    GUESSES,
    SOLVER,
    assemble,
    baseline_guesses,
    cache_path,
    compare,
    level_set_guess,
    lower_bounds,
    store,
    with_pilot,
)
from uavflow.reference.trajopt import Episodes, upper_bounds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--stride", type=int, default=2)
    for f in dataclasses.fields(SOLVER):
        ap.add_argument(f"--{f.name.replace('_', '-')}", type=type(getattr(SOLVER, f.name)),
                        default=getattr(SOLVER, f.name), help=f"solver {f.name}")
    ap.add_argument("--run", type=Path, action="append", default=[],
                    help="Also fly this run's selected checkpoint on the same episodes and "
                         "add its flights as a guess.")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    solver = dataclasses.replace(SOLVER, **{f.name: getattr(a, f.name)
                                            for f in dataclasses.fields(SOLVER)})

    base = evaluate_baseline("straight", episodes=a.episodes, seed=a.seed)
    flow = open_flow(base.meta["flow"]["path"])
    cfg = EnvConfig.model_validate(base.meta["env"])
    ep = Episodes.from_table(base.table)
    horizon = cfg.max_steps * EnvCore(1, flow, cfg).dt
    sha = base.meta["flow"]["sha256"]

    t0 = time.perf_counter()
    t_lower, paths = lower_bounds(flow, cfg, ep, stride=a.stride, threads=a.threads)
    t_ls = time.perf_counter() - t0
    t0 = time.perf_counter()
    guesses = [*baseline_guesses(flow, cfg, a.seed, a.episodes, 100, ep),
               level_set_guess(flow, cfg, ep, paths)]
    t_guess = time.perf_counter() - t0
    t0 = time.perf_counter()
    up = upper_bounds(flow, cfg, ep, guesses, solver)
    t_opt = time.perf_counter() - t0
    ref = assemble(t_lower, up, horizon)
    cls = ref["class"]
    path = cache_path(sha, cfg, ep, a.stride, solver)
    if path is not None:  # what `uavflow eval --reference` / `--policy optimal` then read
        store(path, ref)

    n = a.episodes
    fin = np.isfinite(up["t_upper"])
    total = t_ls + t_guess + t_opt
    won_by = {name: int(np.sum(up["guess"] == i)) for i, name in enumerate(GUESSES)}
    lines = [
        f"# Reference bounds on the built-in held-out record ({n} episodes, seed {a.seed})",
        "",
        f"flow `{Path(base.meta['flow']['path']).name}` (sha256 {sha[:12]}), horizon "
        f"{horizon:.3f}, {a.threads} threads, level-set stride {a.stride}, solver "
        f"{dataclasses.asdict(solver)}, guesses: {', '.join(GUESSES)}",
        "",
        "| part | total (s) | per episode (s) |",
        "|---|---|---|",
        f"| lower bound (level set + its paths) | {t_ls:.1f} | {t_ls / n:.3f} |",
        f"| guesses (two baselines flown, level-set paths tracked) | {t_guess:.1f} | "
        f"{t_guess / n:.4f} |",
        f"| upper bound (optimise + replay) | {t_opt:.1f} | {t_opt / n:.3f} |",
        f"| both | {total:.1f} | {total / n:.3f} |",
        "",
        "| class | episodes | fraction |",
        "|---|---|---|",
        *[f"| {c} | {int(np.sum(cls == c))} | {np.mean(cls == c):.3f} |" for c in CLASSES],
        "",
        f"T_lower: mean {np.mean(t_lower[np.isfinite(t_lower)]):.3f}; T_upper (feasible): "
        f"mean {np.mean(up['t_upper'][fin]):.3f}, median {np.median(up['t_upper'][fin]):.3f}; "
        f"T_upper / T_lower median {np.median(up['t_upper'][fin] / t_lower[fin]):.2f}; "
        f"fastest flight from each guess: {won_by}",
        f"baselines' own SR on these episodes: straight "
        f"{np.mean(base.table['outcome'] == 'success'):.3f}",
    ]
    for run in a.run:
        from uavflow.evaluate import evaluate_run

        res = evaluate_run(run, "selected", base.meta["flow"]["path"], a.episodes, a.seed)
        assert np.array_equal(Episodes.from_table(res.table).start, ep.start)
        t0 = time.perf_counter()
        mine = with_pilot(ref, flow, cfg, ep, res.trajectories["action"], cache=False,
                          solver=solver)  # timed: not read from the cache
        t_pilot = time.perf_counter() - t0
        won = np.mean(res.table["outcome"] == "success")
        for label, r in (("pilot-free reference", ref), ("its flights as a guess", mine)):
            c = compare(r, res.table)
            q = c["t_rl_over_t_upper"]
            lines += ["", f"run `{run.name}` (selected), {label}: SR {won:.3f}; classes with "
                      f"its successes as proof {c['classes']}; failures by class "
                      f"{c['failures_by_class']}; T_RL / T_upper (steps) on {q['n']} "
                      f"successes with a T_upper: mean {q['mean']:.3f}, median "
                      f"{q['median']:.3f}; T_upper median {c['t_upper']['median']:.3f}"]
        lines += [f"(its flights as a guess: {t_pilot:.1f} s)"]
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out:
        a.out.write_text(text)


if __name__ == "__main__":
    main()
