"""Training throughput (env steps/s) of our three agents and of sb3-contrib's RecurrentPPO.

All on the urban env (default env preset) over the same flow, in one process. Our agents
train whole iterations (collect + update) after one warm-up iteration (JIT compilation),
round-robin with sb3-contrib's RecurrentPPO (one SB3 update per round), with 1 torch thread
(and then 2, to justify the choice). Env steps / wall-clock seconds. The machine is
shared, so figures are noisy; the script never asserts on them.

    .venv/bin/python benchmarks/bench_train.py [--flow FILE] [--rounds 7] [--out FILE]
"""

from __future__ import annotations

import argparse
import importlib
import platform
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

from uavflow.agents import agent_preset, make_agent
from uavflow.envs import EnvConfig, UrbanFlowEnv, UrbanFlowVectorEnv
from uavflow.flow.dataset import open_flow

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_gemm import GemmBoundIterations  # noqa: E402

#: The last commit before the fused PPO+LSTM network (issue 14): "today's" implementation.
LSTM_BASELINE = "bfc34637b9ddb6281d83b433ad1376f4c75853e6"


def agents_at(rev: str):
    """``uavflow.agents`` as it was at git revision ``rev``, imported under another name (the
    env and everything outside ``agents`` stay current), for old-vs-new runs in one process."""
    name = f"uavflow_agents_{rev[:10]}"
    if name in sys.modules:
        return sys.modules[name]
    root = Path(tempfile.gettempdir()) / "uavflow_bench_agents"
    (root / name).mkdir(parents=True, exist_ok=True)
    files = subprocess.run(["git", "ls-tree", "--name-only", rev, "src/uavflow/agents/"],
                           capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        text = subprocess.run(["git", "show", f"{rev}:{f}"], capture_output=True, text=True,
                              check=True).stdout
        (root / name / Path(f).name).write_text(text.replace("uavflow.agents", name))
    sys.path.insert(0, str(root))
    return importlib.import_module(name)


def make_ours(algo: str, preset: str, flow, env_config, agents=None, **update):
    """One of our agents, warmed up; ``agents``: the ``uavflow.agents`` module to take it from
    (default: the current one; see :func:`agents_at`); ``update``: config fields to change."""
    make, presets = (make_agent, agent_preset) if agents is None else (agents.make_agent,
                                                                       agents.agent_preset)
    config = presets(algo, preset).model_copy(update=update)
    if algo == "td3":  # same per-step cost, shorter iterations so rounds stay short
        config = config.model_copy(update={"iteration_steps": 1000})
    agent = make(config, UrbanFlowVectorEnv(config.num_envs, flow, env_config), seed=0)
    agent.train_iteration()  # warm-up: numba compilation, allocator
    if algo == "td3":  # measure with learning on, as in the bulk of a run
        agent.env_steps = max(agent.env_steps, config.learning_starts)
    return agent


def bench_ours(agents: dict, rounds: int) -> list[dict]:
    """Round-robin: each round trains one iteration of every agent, so load drifts on the
    shared machine hit all agents alike; report the median steps/s over rounds, per wall
    second and per CPU second of this process (less sensitive to other users' load)."""
    rates: dict = {key: [] for key in agents}
    cpu: dict = {key: [] for key in agents}
    for _ in range(rounds):
        for key, (agent, threads) in agents.items():
            torch.set_num_threads(threads)
            steps, t0, c0 = agent.env_steps, time.perf_counter(), time.process_time()
            agent.train_iteration()
            rates[key].append((agent.env_steps - steps) / (time.perf_counter() - t0))
            cpu[key].append((agent.env_steps - steps) / (time.process_time() - c0))
    rows = []
    for (algo, preset, threads), r in rates.items():
        agent = agents[(algo, preset, threads)][0]
        name = algo if algo.startswith(("sb3", "today", "GEMM")) else f"uavflow {algo}"
        rows.append({"agent": name, "preset": preset, "threads": threads,
                     "envs": agent.env.num_envs, "steps_per_iteration": agent.steps_per_iteration,
                     "steps_per_s": float(np.median(r)), "min": min(r), "max": max(r),
                     "rounds": r,
                     "steps_per_cpu_s": float(np.median(cpu[(algo, preset, threads)]))})
    return rows


class RecurrentPPOIterations:
    """sb3-contrib's RecurrentPPO with the paper-sized net (64-32 MLPs, LSTM 16), the same
    batch, minibatch, epochs and lr as our ``default`` preset, on the same env (16 single
    envs in a DummyVecEnv, the usual SB3 setup). ``train_iteration`` = one SB3 update."""

    def __init__(self, flow, env_config, n_envs: int = 16) -> None:
        from sb3_contrib import RecurrentPPO
        from stable_baselines3.common.vec_env import DummyVecEnv

        ours = agent_preset("ppo-lstm", "default")
        vec = DummyVecEnv([lambda: UrbanFlowEnv(flow, env_config) for _ in range(n_envs)])
        self.steps_per_iteration = ours.steps_per_update
        self.model = RecurrentPPO(
            "MlpLstmPolicy", vec, n_steps=self.steps_per_iteration // n_envs,
            batch_size=ours.minibatch_size, n_epochs=ours.epochs, learning_rate=ours.lr,
            gamma=ours.gamma, gae_lambda=ours.gae_lambda, clip_range=ours.clip, seed=0,
            device="cpu", verbose=0, policy_kwargs={"lstm_hidden_size": 16, "net_arch": [64, 32]})
        self.env = vec
        self.env_steps = 0
        self.train_iteration()

    def train_iteration(self) -> None:
        self.model.learn(self.steps_per_iteration, reset_num_timesteps=False)
        self.env_steps = self.model.num_timesteps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flow", type=Path, help="flow file (default: the built-in one)")
    parser.add_argument("--rounds", type=int, default=7, help="interleaved rounds")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/train.md"))
    parser.add_argument("--skip-sb3", action="store_true")
    parser.add_argument("--lstm-baseline", default=LSTM_BASELINE,
                        help="git revision whose PPO+LSTM runs beside ours as today's")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.flow is None:
        from uavflow.flow.builtin import default_flow_path

        args.flow = default_flow_path("train")
    flow = open_flow(args.flow)
    env_config = EnvConfig.preset("default")
    agents = {}
    for algo, preset in (("ppo", "default"), ("ppo-lstm", "default"), ("td3", "default"),
                         ("ppo", "paper"), ("ppo-lstm", "paper"), ("td3", "paper")):
        agents[(algo, preset, 1)] = (make_ours(algo, preset, flow, env_config), 1)
    today = f"today ppo-lstm ({args.lstm_baseline[:7]})"
    old = agents_at(args.lstm_baseline)
    for preset in ("default", "paper"):
        agents[(today, preset, 1)] = (make_ours("ppo-lstm", preset, flow, env_config, old), 1)
    # The authors' schedule (240 gradient steps per 20,480-step batch); today's code has no
    # `authors` preset, so it runs its speed-relevant part: `paper` with 120 epochs.
    agents[("ppo-lstm", "authors", 1)] = (make_ours("ppo-lstm", "authors", flow, env_config), 1)
    agents[(today, "paper, epochs=120", 1)] = (
        make_ours("ppo-lstm", "paper", flow, env_config, old, epochs=120), 1)
    today_td3 = f"today td3 ({args.lstm_baseline[:7]})"
    for preset in ("default", "paper"):  # TD3 beside its own GEMM bound (bench_gemm.py)
        agents[(today_td3, preset, 1)] = (make_ours("td3", preset, flow, env_config, old), 1)
        td3 = agents[("td3", preset, 1)][0]
        agents[("GEMM bound of td3", preset, 1)] = (GemmBoundIterations(
            td3.config, td3.obs_dim, td3.act_dim, td3.steps_per_iteration), 1)
    if not args.skip_sb3:
        agents[("sb3-contrib RecurrentPPO", "default", 1)] = (
            RecurrentPPOIterations(flow, env_config), 1)
    rows = bench_ours(agents, args.rounds)
    torch.set_num_threads(2)  # the same two agents with 2 threads, in their own rounds
    two = {(algo, "default", 2): (make_ours(algo, "default", flow, env_config), 2)
           for algo in ("ppo", "ppo-lstm")}
    # The authors' schedule is update-bound on minibatches of 10,240 steps, where the matrix
    # products are large enough for a second thread to pay.
    two[("ppo-lstm", "authors", 2)] = (make_ours("ppo-lstm", "authors", flow, env_config), 2)
    for preset in ("default", "paper"):  # TD3's 256-wide layers: does a second thread pay?
        two[("td3", preset, 2)] = (make_ours("td3", preset, flow, env_config), 2)
    rows += bench_ours(two, max(2, args.rounds // 3))
    torch.set_num_threads(1)
    for row in rows:
        print({k: v for k, v in row.items() if k != "rounds"}, flush=True)
    by = {(r["agent"], r["preset"], r["threads"]): r["steps_per_s"] for r in rows}
    lstm, ppo = by[("uavflow ppo-lstm", "default", 1)], by[("uavflow ppo", "default", 1)]
    lstm_p, ppo_p = by[("uavflow ppo-lstm", "paper", 1)], by[("uavflow ppo", "paper", 1)]
    lines = [
        "# Training throughput (env steps/s)", "",
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {platform.node()}, {platform.processor() or ''}"
        f" torch {torch.__version__}; flow `{args.flow.name}`; env preset `default`. "
        f"Median of {args.rounds} interleaved rounds of one training iteration (collect + "
        "update) per agent; min/max show the noise of the shared 2-core machine.", "",
        "Command: `.venv/bin/python benchmarks/bench_train.py`", "",
        "| agent | preset | torch threads | envs | steps/iteration | steps/s (median) "
        "| min | max | steps/CPU-s (median) |", "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(f"| {r['agent']} | {r['preset']} | {r['threads']} | {r['envs']} | "
                     f"{r['steps_per_iteration']:,} | {r['steps_per_s']:,.0f} | "
                     f"{r['min']:,.0f} | {r['max']:,.0f} | {r['steps_per_cpu_s']:,.0f} |")
    lines += ["", f"PPO+LSTM / PPO: {lstm / ppo:.2f} (default presets), {lstm_p / ppo_p:.2f} "
              "(paper presets); target >= 0.5"]
    cpu = {(r["agent"], r["preset"], r["threads"]): r["steps_per_cpu_s"] for r in rows}
    pairs = (("default", "default"), ("paper", "paper"), ("authors", "paper, epochs=120"))
    for label, d in (("wall", by), ("CPU", cpu)):
        r = [d[("uavflow ppo-lstm", ours, 1)] / d[(today, theirs, 1)] for ours, theirs in pairs]
        lines.append(f"PPO+LSTM / today's ({args.lstm_baseline[:7]}), {label} time: {r[0]:.2f}x "
                     f"(default preset), {r[1]:.2f}x (paper preset), {r[2]:.2f}x (the authors' "
                     "schedule); target >= 3x")
    for label, d in (("wall", by), ("CPU", cpu)):
        auth, auth_today = (d[("uavflow ppo-lstm", "authors", 1)],
                            d[(today, "paper, epochs=120", 1)])
        lines.append(f"PPO+LSTM, the authors' schedule (`authors` preset; today's: `paper` with "
                     f"120 epochs), {label} time: {1e6 / auth:.0f} s per 1M env steps, a 61M-step "
                     f"run {61e6 / auth / 3600:.2f} h (today's {1e6 / auth_today:.0f} s, "
                     f"{61e6 / auth_today / 3600:.2f} h); target <= 3 h")
    auth1, auth2 = (by[("uavflow ppo-lstm", "authors", t)] for t in (1, 2))
    lines.append(f"PPO+LSTM, the authors' schedule with 2 torch threads (the update's matrix "
                 f"products on both cores): {1e6 / auth2:.0f} s per 1M env steps, a 61M-step run "
                 f"{61e6 / auth2 / 3600:.2f} h ({auth2 / auth1:.2f}x one thread)")
    for preset, goal in (("paper", 330), ("default", 1200)):
        td3, bound = by[("uavflow td3", preset, 1)], by[("GEMM bound of td3", preset, 1)]
        lines.append(f"TD3 `{preset}` ({agent_preset('td3', preset).updates_per_step:g} "
                     f"updates/step): {td3:,.0f} steps/s (target >= {goal}), "
                     f"{td3 / by[(today_td3, preset, 1)]:.2f}x today's, {td3 / bound:.2f} of "
                     f"its GEMM bound ({bound:,.0f} steps/s, the same rounds); with 2 torch "
                     f"threads {by[('uavflow td3', preset, 2)]:,.0f} (own rounds)")
    if ("sb3-contrib RecurrentPPO", "default", 1) in by:
        ratio = lstm / by[("sb3-contrib RecurrentPPO", "default", 1)]
        ratio_cpu = (cpu[("uavflow ppo-lstm", "default", 1)]
                     / cpu[("sb3-contrib RecurrentPPO", "default", 1)])
        lines.append(f"PPO+LSTM / RecurrentPPO: {ratio:.1f}x wall time, {ratio_cpu:.1f}x CPU "
                     "time (target >= 30x)")
    # The machine's speed drifts by up to 2x within minutes (a shared VM): a ratio of two
    # medians can pair a fast phase with a slow one; a ratio within one round cannot.
    per = {(r["agent"], r["preset"], r["threads"]): r["rounds"] for r in rows}
    lines += ["", "Paired ratios (the two agents in the same round; median [min, max] over the "
              f"{args.rounds} rounds), the figures to quote:"]
    paired = [(("uavflow ppo-lstm", "default", 1), (today, "default", 1),
              "PPO+LSTM / today's, `default` (target >= 3x)"),
             (("uavflow ppo-lstm", "paper", 1), (today, "paper", 1),
              "PPO+LSTM / today's, `paper`"),
             (("uavflow ppo-lstm", "authors", 1), (today, "paper, epochs=120", 1),
              "PPO+LSTM / today's, the authors' schedule (target >= 3x)"),
             (("uavflow ppo-lstm", "default", 1), ("sb3-contrib RecurrentPPO", "default", 1),
              "PPO+LSTM / RecurrentPPO (target >= 30x)"),
             (("uavflow td3", "paper", 1), ("GEMM bound of td3", "paper", 1),
              "TD3 `paper` / its GEMM bound"),
             (("uavflow td3", "default", 1), ("GEMM bound of td3", "default", 1),
              "TD3 `default` / its GEMM bound")]
    for a, b, label in paired:
        if a in per and b in per:
            q = np.array(per[a]) / np.array(per[b])
            lines.append(f"- {label}: {np.median(q):.2f}x [{q.min():.2f}, {q.max():.2f}]")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from uavflow.io import atomic_write_text

    atomic_write_text(args.out, "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
