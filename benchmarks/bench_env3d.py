"""Env steps per second of the 3D urban env (``uavflow/UrbanFlow3D-v0``) on one core.

    OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 .venv/bin/python benchmarks/bench_env3d.py

The flow is ``--flow PATH`` (a 3D record, e.g. from ``uavflow flow generate urban3d``) or a
synthetic record of the generator's default output size (8 nodes per h on x [-2, 4],
y [0, 3], z [-2, 2]: 49 x 25 x 33 nodes, 300 frames, 146 MB of float32 (u, v, w)). Random
actions, NEXT_STEP autoresets included, ``default`` preset (ground rays, motion sensors;
one row with the ``body`` preset).
The 2D env at N = 4096 on its paper-size synthetic record runs in the same rounds, for
scale. Each figure is the median over ``--rounds`` interleaved rounds (the box is shared).
Writes ``benchmarks/results/env3d.md``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from uavflow.envs import UrbanFlow3DEnv, UrbanFlow3DVectorEnv, UrbanFlowVectorEnv  # noqa: E402
from uavflow.envs.testing import paper_geometry_flow, paper_geometry_flow3d  # noqa: E402
from uavflow.flow.dataset import open_flow3d  # noqa: E402
from uavflow.io import atomic_write_text  # noqa: E402

OUT = Path(__file__).parent / "results" / "env3d.md"


def _vector_run(env, n: int, steps: int):
    env.reset(seed=0)
    sp = env.single_action_space
    acts = np.random.default_rng(0).uniform(sp.low, sp.high, (64, n, sp.shape[0])
                                            ).astype(np.float32)
    env.step(acts[0])  # load the compiled kernel

    def run() -> float:
        t0 = time.perf_counter()
        for s in range(steps):
            env.step(acts[s % 64])
        return n * steps / (time.perf_counter() - t0)

    return run


def _single_run(env, steps: int):
    sp = env.action_space
    acts = np.random.default_rng(0).uniform(sp.low, sp.high, (256, sp.shape[0])
                                            ).astype(np.float32)
    env.reset(seed=0)

    def run() -> float:
        t0 = time.perf_counter()
        for s in range(steps):
            _, _, term, trunc, _ = env.step(acts[s % 256])
            if term or trunc:
                env.reset()
        return steps / (time.perf_counter() - t0)

    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flow", type=Path, default=None, help="a 3D flow record")
    ap.add_argument("--env-steps", type=int, default=1_000_000, help="per batched measurement")
    ap.add_argument("--single-steps", type=int, default=20_000)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()

    if args.flow is not None:
        flow = open_flow3d(args.flow)
        name = f"`{args.flow.name}`"
    else:
        flow = paper_geometry_flow3d("waves", frames=300, spacing=0.125)
        name = "synthetic (`paper_geometry_flow3d(frames=300, spacing=0.125)`)"
    name += f" ({flow.nt} x {flow.z.size} x {flow.y.size} x {flow.x.size})"
    runs = {}
    for n in (64, 1024, 4096):
        runs[f"UrbanFlow3DVectorEnv, N = {n}"] = _vector_run(
            UrbanFlow3DVectorEnv(n, flow), n, max(args.env_steps // n, 20))
    runs["UrbanFlow3DVectorEnv, N = 4096, `body` preset"] = _vector_run(
        UrbanFlow3DVectorEnv(4096, flow, "body"), 4096, max(args.env_steps // 4096, 20))
    runs["UrbanFlow3DEnv (the class), Python loop"] = _single_run(UrbanFlow3DEnv(flow),
                                                                  args.single_steps)
    flow2d = paper_geometry_flow("waves", frames=300, spacing=0.025)
    runs["2D UrbanFlowVectorEnv, N = 4096 (for scale)"] = _vector_run(
        UrbanFlowVectorEnv(4096, flow2d), 4096, max(args.env_steps // 4096, 20))
    got: dict[str, list[float]] = {k: [] for k in runs}
    for r in range(args.rounds):
        for k, run in runs.items():
            got[k].append(run())
        print(f"round {r + 1}: " + ", ".join(f"{v[-1]:,.0f}" for v in got.values()), flush=True)
    med = {k: float(np.median(v)) for k, v in got.items()}
    lines = [
        "# 3D urban env throughput",
        "",
        "Written by `benchmarks/bench_env3d.py` (command: `OMP_NUM_THREADS=1 "
        "NUMBA_NUM_THREADS=1 .venv/bin/python benchmarks/bench_env3d.py`).",
        "",
        f"- flow: {name}, `default` preset unless named (16 + 7 observations, 12 rays)",
        f"- machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores "
        f"(shared with other jobs: median of {args.rounds} interleaved rounds), one thread",
        f"- date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}",
        "",
        "| environment | env steps/s (wall, median) | min | max |",
        "|---|---:|---:|---:|",
    ]
    lines += [f"| {k} | {med[k]:,.0f} | {min(v):,.0f} | {max(v):,.0f} |" for k, v in got.items()]
    lines += ["", "Target: >= 300,000 env steps/s at N = 4096 on one core.", ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
