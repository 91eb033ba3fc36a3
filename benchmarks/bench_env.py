"""Env steps per second of the urban env: batched at several N, and the single env in a loop.

    OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 .venv/bin/python benchmarks/bench_env.py

Runs on one thread (the kernel is serial). The flow is ``--flow PATH`` if given, else the
built-in training record (300 frames on a 241 x 121 grid, 70 MB of float32 (u, v); generated
on first use), or with ``--synthetic`` a synthetic record of the same size. Random
actions, NEXT_STEP autoresets included. Writes ``benchmarks/results/env.md``. Timings on a
shared machine are noisy: each figure is the best of ``--repeats`` runs.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import uavflow  # noqa: E402, F401
from uavflow.envs import UrbanFlowEnv, UrbanFlowVectorEnv  # noqa: E402
from uavflow.envs.testing import paper_geometry_flow  # noqa: E402
from uavflow.flow.dataset import FlowField, open_flow  # noqa: E402
from uavflow.io import atomic_write_text  # noqa: E402

OUT = Path(__file__).parent / "results" / "env.md"


def _actions(space: gym.spaces.Box, n: int, k: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(space.low, space.high, (k, n, 2)).astype(np.float32)


def _timed(fn, repeats: int) -> tuple[float, float]:
    """Best wall-clock and best CPU (process) seconds of ``fn`` over ``repeats`` runs."""
    wall = cpu = np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu


def bench_vector(flow: FlowField, n: int, env_steps: int, repeats: int) -> tuple[float, float]:
    env = UrbanFlowVectorEnv(n, flow)
    env.reset(seed=0)
    k = max(env_steps // n, 20)
    acts = _actions(env.single_action_space, n, 64)
    env.step(acts[0])  # compile / load the cached kernel

    def run() -> None:
        for s in range(k):
            env.step(acts[s % 64])

    wall, cpu = _timed(run, repeats)
    return n * k / wall, n * k / cpu


def bench_single(env: gym.Env, steps: int, repeats: int) -> tuple[float, float]:
    acts = _actions(env.action_space, 1, 256)[:, 0]
    env.reset(seed=0)

    def run() -> None:
        for s in range(steps):
            _, _, term, trunc, _ = env.step(acts[s % 256])
            if term or trunc:
                env.reset()

    wall, cpu = _timed(run, repeats)
    return steps / wall, steps / cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flow", type=Path, default=None)
    ap.add_argument("--synthetic", action="store_true", help="synthetic paper-size record")
    ap.add_argument("--env-steps", type=int, default=1_000_000, help="per batched measurement")
    ap.add_argument("--single-steps", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()

    if args.synthetic:
        flow = paper_geometry_flow("waves", frames=300, spacing=0.025)
        flow_name = "synthetic paper-size record (300 x 121 x 241, `paper_geometry_flow`)"
    else:
        if args.flow is None:
            from uavflow.flow.builtin import default_flow_path

            args.flow = default_flow_path("train")
        flow = open_flow(args.flow)
        flow_name = f"`{args.flow.name}` ({flow.nt} x {flow.y.size} x {flow.x.size})"
    rows = []
    for n in (1, 64, 1024, 4096):
        sps = bench_vector(flow, n, args.env_steps if n > 1 else args.single_steps,
                           args.repeats)
        rows.append((f"UrbanFlowVectorEnv, N = {n}", *sps))
        print(f"{rows[-1][0]:<46} wall {sps[0]:>11,.0f}  cpu {sps[1]:>11,.0f} env steps/s",
              flush=True)
    single = {
        "UrbanFlowEnv (the class), Python loop": UrbanFlowEnv(flow),
        'gym.make("uavflow/UrbanFlow-v0"), Python loop': gym.make(
            "uavflow/UrbanFlow-v0", flow=flow),
    }
    for name, env in single.items():
        sps = bench_single(env, args.single_steps, args.repeats)
        rows.append((name, *sps))
        print(f"{name:<46} wall {sps[0]:>11,.0f}  cpu {sps[1]:>11,.0f} env steps/s",
              flush=True)
    base_wall, base_cpu = rows[4][1], rows[4][2]
    lines = [
        "# Urban env throughput",
        "",
        "Written by `benchmarks/bench_env.py` (command: `OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 "
        ".venv/bin/python benchmarks/bench_env.py`).",
        "",
        f"- flow: {flow_name}",
        f"- machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores "
        "(shared with other jobs: figures are noisy, best of "
        f"{args.repeats} runs), one thread",
        f"- date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}",
        "",
        "Wall: env steps per wall-clock second. CPU: per second of CPU time of this process "
        "(the figure that holds when the machine is not shared). Ratios are against the "
        "single env class in a Python loop.",
        "",
        "| environment | env steps/s (wall) | ratio | env steps/s (CPU) | ratio |",
        "|---|---:|---:|---:|---:|",
    ]
    lines += [f"| {name} | {w:,.0f} | {w / base_wall:.1f}x | {c:,.0f} | {c / base_cpu:.1f}x |"
              for name, w, c in rows]
    lines += ["", "Targets: >= 1,000,000 env steps/s at N = 4096 on one thread, and >= 50x "
              "the single-env loop.", ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, "\n".join(lines))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
