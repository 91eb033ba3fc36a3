"""Issue 14's speed ratios, measured pairwise: our PPO+LSTM against a reference, one training
iteration each, alternating, many rounds.

`bench_train.py` times about twenty agents per round, a minute apart at their two ends, and
this VM's speed drifts by up to 2x within minutes; here each ratio comes from two iterations
run back to back, so a drift hits both. Pairs (1 torch thread):

- ``default``: our PPO+LSTM against today's (bfc3463), the `default` preset (issue 14: >= 3x);
- ``recurrent``: against sb3-contrib's RecurrentPPO, same env, network size, batch, epochs and
  learning rate (>= 30x);
- ``authors``: the authors' schedule (`authors`; today's code: `paper` with 120 epochs, the
  same batch, minibatch and gradient-step count) (>= 3x; a 61M-step run <= 3 h).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_pair.py [--pairs default recurrent
        authors] [--rounds 30] [--out benchmarks/results/train_paired.md]

About 7 minutes with the default rounds. Never asserts on the figures.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_train import LSTM_BASELINE, RecurrentPPOIterations, agents_at, make_ours  # noqa: E402

from uavflow.envs import EnvConfig  # noqa: E402
from uavflow.flow.builtin import default_flow_path  # noqa: E402
from uavflow.flow.dataset import open_flow  # noqa: E402
from uavflow.io import atomic_write_text  # noqa: E402

#: pair -> (label, target ratio, default rounds)
PAIRS = {"default": ("PPO+LSTM `default` / today's", 3.0, 30),
         "recurrent": ("PPO+LSTM `default` / RecurrentPPO", 30.0, 10),
         "authors": ("PPO+LSTM, the authors' schedule / today's", 3.0, 6)}


def rate(agent) -> float:
    steps, t0 = agent.env_steps, time.perf_counter()
    agent.train_iteration()
    return (agent.env_steps - steps) / (time.perf_counter() - t0)


def measure(ours, theirs, rounds: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-round steps/s of both; the order inside a round alternates."""
    a, b = [], []
    for k in range(rounds):
        if k % 2:
            b.append(rate(theirs))
            a.append(rate(ours))
        else:
            a.append(rate(ours))
            b.append(rate(theirs))
    return np.array(a), np.array(b)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", nargs="+", choices=list(PAIRS), default=list(PAIRS))
    parser.add_argument("--rounds", type=int, help="rounds per pair (default: per pair)")
    parser.add_argument("--baseline", default=LSTM_BASELINE, help="git revision of today's")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/train_paired.md"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    flow = open_flow(default_flow_path("train"))
    env_config = EnvConfig.preset("default")
    old = agents_at(args.baseline)
    lines = ["# Training speed, paired ratios (issue 14)", "",
             f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {platform.node()}, torch "
             f"{torch.__version__}, 1 torch thread. Each round trains one iteration of each "
             "agent back to back (order alternating); the ratio is per round. Command: "
             "`OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_pair.py`", "",
             "| pair | rounds | ratio: median | IQR | min | max | target | ours steps/s "
             "(median) | theirs steps/s (median) |", "|---|---:|---:|---|---:|---:|---:|---:|---:|"]
    extra = []
    for name in args.pairs:
        label, target, default_rounds = PAIRS[name]
        rounds = args.rounds or default_rounds
        if name == "default":
            ours = make_ours("ppo-lstm", "default", flow, env_config)
            theirs = make_ours("ppo-lstm", "default", flow, env_config, old)
        elif name == "recurrent":
            ours = make_ours("ppo-lstm", "default", flow, env_config)
            theirs = RecurrentPPOIterations(flow, env_config)
        else:
            ours = make_ours("ppo-lstm", "authors", flow, env_config)
            theirs = make_ours("ppo-lstm", "paper", flow, env_config, old, epochs=120)
        a, b = measure(ours, theirs, rounds)
        q = a / b
        lo, hi = np.percentile(q, [25, 75])
        lines.append(f"| {label} | {rounds} | **{np.median(q):.2f}x** | {lo:.2f}-{hi:.2f} | "
                     f"{q.min():.2f} | {q.max():.2f} | >= {target:g}x | {np.median(a):,.0f} | "
                     f"{np.median(b):,.0f} |")
        print(lines[-1], flush=True)
        if name == "authors":
            s = 1e6 / np.median(a)
            extra.append(f"- The authors' schedule: {s:.0f} s per 1M env steps (median round), a "
                         f"61M-step run {61 * s / 3600:.2f} h on one core of this machine "
                         f"(target <= 3 h); today's {61e6 / np.median(b) / 3600:.2f} h.")
    atomic_write_text(args.out, "\n".join(lines + [""] + extra) + "\n")
    print("\n".join(extra))


if __name__ == "__main__":
    main()
