"""Learning curves of today's PPO+LSTM (or PPO) against the current one (issue 14), same seeds.

The sped-up code computes float32 tanh/sigmoid with a rational approximation (the fused
network, ``uavflow.agents.lstm_kernel``), the PPO loss with float64 sums
(``uavflow.agents.ppo_loss``) and sums in other orders, so runs are not bit-identical to the
old implementation; this checks that they learn alike: ``--seeds`` seeds of the ``default``
preset for ``--steps`` env steps each, both implementations on the same env and seed,
reporting the rolling training success rate (last 100 episodes) at a few checkpoints and at
the end. 1 torch thread.

    .venv/bin/python benchmarks/ppo_lstm_curves.py [--algo ppo-lstm] [--steps 300000]
        [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path

import numpy as np
import torch
from bench_train import LSTM_BASELINE, agents_at

import uavflow.agents as current
from uavflow.envs import EnvConfig, UrbanFlowVectorEnv
from uavflow.flow.builtin import default_flow_path
from uavflow.flow.dataset import open_flow


def curve(agents, flow, seed: int, steps: int,
          algo: str = "ppo-lstm") -> tuple[list[tuple[int, float]], float]:
    config = agents.agent_preset(algo, "default")
    env = UrbanFlowVectorEnv(config.num_envs, flow, EnvConfig.preset("default"))
    agent = agents.make_agent(config, env, seed=seed)
    points, t0 = [], time.perf_counter()
    agent.total_steps = steps
    while agent.env_steps < steps:
        m = agent.train_iteration()
        points.append((int(m["env_steps"]), float(m["rolling_success_rate"])))
    return points, time.perf_counter() - t0


def late(run: dict, steps: int) -> float:
    """Mean rolling success rate over the iterations in the last quarter of the run."""
    return float(np.mean([sr for s, sr in run["points"] if s > 3 * steps // 4]))


def train_all(args) -> list[dict]:
    torch.set_num_threads(1)
    flow = open_flow(default_flow_path("train"))
    head = subprocess.run(["git", "rev-parse", "--short=7", "HEAD"], capture_output=True,
                          text=True, check=True).stdout.strip()
    impls = {f"today ({args.baseline[:7]})": agents_at(args.baseline),
             f"current ({head})": current}
    runs = []
    for seed in args.seeds:
        for name, agents in impls.items():
            points, wall = curve(agents, flow, seed, args.steps, args.algo)
            runs.append({"impl": name, "seed": seed, "points": points, "wall_s": wall})
            print(name, seed, f"final SR {points[-1][1]:.3f}  {wall:.0f} s", flush=True)
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", choices=["ppo-lstm", "ppo"], default="ppo-lstm")
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--baseline", default=LSTM_BASELINE, help="git revision of today's")
    parser.add_argument("--out", type=Path,
                        help="report stem (default: benchmarks/results/ppo_lstm_curves, or "
                        "ppo_curves for --algo ppo)")
    parser.add_argument("--from-json", type=Path, nargs="+",
                        help="rebuild the table from these earlier runs' JSON (no training)")
    args = parser.parse_args()
    if args.out is None:
        stem = "ppo_lstm_curves" if args.algo == "ppo-lstm" else "ppo_curves"
        args.out = Path("benchmarks/results") / stem
    if args.from_json:
        runs = [r for f in args.from_json for r in json.loads(f.read_text())]
        args.seeds = sorted({r["seed"] for r in runs})
    else:
        runs = train_all(args)
    impls = list(dict.fromkeys(r["impl"] for r in runs))
    marks = [args.steps // 4, args.steps // 2, 3 * args.steps // 4, args.steps]
    name = "PPO+LSTM" if args.algo == "ppo-lstm" else "PPO"
    lines = [f"# {name} learning curves: today's vs current", "",
             f"`default` preset, {args.steps:,} env steps, seeds {args.seeds}; rolling training "
             "success rate (last 100 episodes) at the first iteration past each mark, and its "
             "mean over the iterations of the last quarter. Wall times are of a shared, busy "
             "machine (see bench_train.py for speed). Command: "
             f"`.venv/bin/python benchmarks/ppo_lstm_curves.py --algo {args.algo} --seeds "
             f"{' '.join(map(str, args.seeds))}`", "",
             "| impl | seed | " + " | ".join(f"{m:,}" for m in marks) + " | last quarter "
             "| wall s |", "|---|---:|" + "---:|" * (len(marks) + 2)]
    for r in runs:
        at = [next(sr for s, sr in r["points"] if s >= m) for m in marks]
        lines.append(f"| {r['impl']} | {r['seed']} | " + " | ".join(f"{v:.2f}" for v in at)
                     + f" | {late(r, args.steps):.2f} | {r['wall_s']:.0f} |")
    lines.append("")
    for name in impls:
        final = [r["points"][-1][1] for r in runs if r["impl"] == name]
        lq = [late(r, args.steps) for r in runs if r["impl"] == name]
        lines.append(f"- {name}: final SR mean {np.mean(final):.3f} (min {min(final):.2f}, max "
                     f"{max(final):.2f}, seed std {np.std(final, ddof=1):.3f}); last-quarter "
                     f"mean {np.mean(lq):.3f} (seed std {np.std(lq, ddof=1):.3f})")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if not args.from_json:
        args.out.with_suffix(".json").write_text(json.dumps(runs))
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
