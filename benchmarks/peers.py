"""Us against the libraries a user would otherwise pick: Stable-Baselines3 PPO and TD3 and
sb3-contrib RecurrentPPO, trained next to our PPO, TD3 and PPO+LSTM on the same env.

Pairs (ours / theirs): ppo-lstm / RecurrentPPO, ppo / SB3 PPO, td3 / SB3 TD3. Both sides:

- the urban env, default env preset, built-in training flow; SB3 gets it through
  ``gymnasium.make("uavflow/UrbanFlow-v0", flow=<the opened record>, ...)`` (one env per
  sub-env in a DummyVecEnv, the usual SB3 setup; they share the record), ours through
  ``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``;
- the same hyperparameters (our ``default`` agent preset mapped onto SB3's arguments: envs,
  steps per update, minibatch, epochs, lr, gamma, lambda, clip, entropy/value coefficients,
  network sizes, reward scale, running observation normalisation via VecNormalize), the same
  env-step budget and 1 torch thread;
- the same evaluation: every ``--eval-every`` env steps, 100 held-out episodes (built-in
  held-out flow, fixed seed, deterministic actions) through ``uavflow.evaluate.run_episodes``,
  and at the end 1000 held-out episodes (eval seed 0: the episodes of ``uavflow eval``).

Differences that remain (SB3 cannot express them): SB3's PPO keeps separate actor and critic
MLPs (ours share one trunk); sb3-contrib's RecurrentPPO puts its LSTM (16) before the MLP and
gives the critic its own LSTM, and feeds it neither the previous action nor the previous
reward; SB3 does not reset every sub-env at the start of an update, as ours does.

The two sides of a pair train round-robin, one evaluation interval at a time, so load drift
on the shared machine hits both alike. Wall time counts training only (evaluations are
excluded on both sides). Runs in parts (``--pairs``, ``--steps``, ``--seed``); each part
writes ``benchmarks/results/peers/<pair>-s<seed>.json`` and the table ``peers.md`` is rebuilt
from all parts::

    .venv/bin/python benchmarks/peers.py --pairs ppo-lstm --steps 1000000
    .venv/bin/python benchmarks/peers.py --pairs ppo td3 --steps 200000
    .venv/bin/python benchmarks/peers.py --table-only
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch

RESULTS = Path("benchmarks/results")
PAIRS = {"ppo-lstm": "sb3-contrib RecurrentPPO", "ppo": "SB3 PPO", "td3": "SB3 TD3"}
ENV_ID = "uavflow/UrbanFlow-v0"
EVAL_EPISODES, EVAL_SEED, FINAL_EPISODES, FINAL_SEED = 100, 1_000_003, 1000, 0
TARGET_SR = 0.95


class SB3Pilot:
    """An SB3 model as a :class:`uavflow.evaluate.Pilot` (obs normalised by its VecNormalize)."""

    def __init__(self, model: Any, vecnorm: Any, name: str) -> None:
        self.model, self.vecnorm, self.name = model, vecnorm, name
        self.recurrent = hasattr(model.policy, "lstm_actor")

    def reset(self, num_envs: int) -> None:
        self.state = None
        self.start = np.ones(num_envs, dtype=bool)

    def act(self, obs: np.ndarray, state: Any, episode_start: np.ndarray) -> Any:
        from uavflow.evaluate import PilotOutput

        del state
        obs = self.vecnorm.normalize_obs(np.asarray(obs, np.float32))
        if self.recurrent:
            action, self.state = self.model.predict(obs, self.state, episode_start=episode_start,
                                                    deterministic=True)
        else:
            action, _ = self.model.predict(obs, deterministic=True)
        return PilotOutput(np.asarray(action, np.float64))

    def observe(self, reward: np.ndarray, terminated: np.ndarray, truncated: np.ndarray) -> None:
        pass


class Ours:
    def __init__(self, algo: str, flow: Any, seed: int, env_config: Any) -> None:
        import gymnasium as gym

        from uavflow.agents import agent_preset, make_agent

        self.name = f"uavflow {algo}"
        self.config = agent_preset(algo, "default")
        env = gym.make_vec(ENV_ID, num_envs=self.config.num_envs,
                           vectorization_mode="vector_entry_point", flow=flow,
                           config=env_config)
        self.agent = make_agent(self.config, env, seed)

    @property
    def env_steps(self) -> int:
        return self.agent.env_steps

    def train_to(self, steps: int) -> None:
        while self.agent.env_steps < steps:
            self.agent.train_iteration()

    def pilot(self) -> Any:
        from uavflow.evaluate import LearnedPilot

        return LearnedPilot(self.agent.policy(), name=self.name)

    def hyperparameters(self) -> dict[str, Any]:
        return self.config.model_dump(mode="json")


class Theirs:
    """The SB3 / sb3-contrib counterpart of our agent ``algo`` with its default preset."""

    def __init__(self, algo: str, flow: Any, seed: int, env_config: Any) -> None:
        import gymnasium as gym
        from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

        from uavflow.agents import agent_preset

        c = agent_preset(algo, "default")
        self.name = PAIRS[algo]

        def make() -> gym.Env:
            env = gym.make(ENV_ID, flow=flow, config=env_config)  # one open record for all
            return gym.wrappers.TransformReward(env, lambda r: r * c.reward_scale)

        self.vecnorm = VecNormalize(DummyVecEnv([make] * c.num_envs), norm_obs=c.obs_norm,
                                    norm_reward=False, gamma=c.gamma)
        common = {"gamma": c.gamma, "seed": seed, "device": "cpu", "verbose": 0}
        if algo == "td3":
            from stable_baselines3 import TD3
            from stable_baselines3.common.noise import NormalActionNoise

            class TD3TwoRates(TD3):
                """SB3's TD3 has one learning rate; keep ours: actor lr_actor, critic lr."""

                def _update_learning_rate(self, optimizers: Any) -> None:
                    pass

            self.kwargs = {
                "learning_rate": c.lr_critic, "buffer_size": c.buffer_size,
                "learning_starts": c.learning_starts, "batch_size": c.batch_size, "tau": c.tau,
                "train_freq": 1, "gradient_steps": max(1, round(c.updates_per_step * c.num_envs)),
                "policy_delay": c.policy_delay, "target_policy_noise": c.target_noise,
                "target_noise_clip": c.target_noise_clip,
                "policy_kwargs": {"net_arch": list(c.hidden)}}
            # SB3 adds the noise to actions scaled to [-1, 1]: units of the bound, as ours.
            noise = NormalActionNoise(np.zeros(2), np.full(2, c.exploration_noise))
            self.model = TD3TwoRates("MlpPolicy", self.vecnorm, action_noise=noise,
                                     **self.kwargs, **common)
            for group in self.model.actor.optimizer.param_groups:
                group["lr"] = c.lr_actor
            self.kwargs["learning_rate (actor)"] = c.lr_actor
        else:
            self.kwargs = {
                "n_steps": c.rollout_steps, "batch_size": c.minibatch_size, "n_epochs": c.epochs,
                "learning_rate": c.lr, "gae_lambda": c.gae_lambda, "clip_range": c.clip,
                "ent_coef": c.entropy_coef, "vf_coef": c.value_coef,
                "max_grad_norm": c.max_grad_norm or 1e9,
                "normalize_advantage": c.normalize_advantages,
                "policy_kwargs": {"net_arch": list(c.hidden), "log_std_init":
                                  float(np.log(c.init_std))}}
            if algo == "ppo-lstm":
                from sb3_contrib import RecurrentPPO

                self.kwargs["policy_kwargs"]["lstm_hidden_size"] = c.lstm_hidden
                self.model = RecurrentPPO("MlpLstmPolicy", self.vecnorm, **self.kwargs, **common)
            else:
                from stable_baselines3 import PPO

                self.model = PPO("MlpPolicy", self.vecnorm, **self.kwargs, **common)

    @property
    def env_steps(self) -> int:
        return int(self.model.num_timesteps)

    def train_to(self, steps: int) -> None:
        if steps > self.env_steps:
            self.model.learn(steps - self.env_steps, reset_num_timesteps=False)

    def pilot(self) -> SB3Pilot:
        return SB3Pilot(self.model, self.vecnorm, self.name)

    def hyperparameters(self) -> dict[str, Any]:
        return json.loads(json.dumps(self.kwargs, default=str))


def evaluate(side: Any, env: Any, episodes: int, seed: int) -> dict[str, float]:
    from uavflow.evaluate import run_episodes

    rates = run_episodes(env, side.pilot(), episodes, seed).summary["rates"]
    return {"success": rates["success"], "crash": rates["crash"]}


def run_pair(algo: str, steps: int, eval_every: int, seed: int) -> dict[str, Any]:
    from uavflow.envs import EnvConfig, UrbanFlowVectorEnv
    from uavflow.flow.builtin import default_flow_path
    from uavflow.flow.dataset import open_flow

    train = open_flow(default_flow_path("train"))
    heldout = open_flow(default_flow_path("heldout"))
    # The speed cap fixed from the training record for both sides and every evaluation, as
    # `uavflow train` freezes it.
    env_config = EnvConfig.preset("default", flow_speed=train.v_ref)
    eval_env = UrbanFlowVectorEnv(EVAL_EPISODES, heldout, env_config)
    final_env = UrbanFlowVectorEnv(100, heldout, env_config)
    sides = [Ours(algo, train, seed, env_config), Theirs(algo, train, seed, env_config)]
    record = [{"name": s.name, "curve": [], "train_s": 0.0, "reached_s": None,
               "reached_steps": None} for s in sides]
    target = 0
    while target < steps:
        target = min(target + eval_every, steps)
        for side, rec in zip(sides, record, strict=True):
            torch.set_num_threads(1)
            t0 = time.perf_counter()
            side.train_to(target)
            rec["train_s"] += time.perf_counter() - t0
            ev = evaluate(side, eval_env, EVAL_EPISODES, EVAL_SEED)
            rec["curve"].append({"env_steps": side.env_steps, "train_s": rec["train_s"],
                                 "sr": ev["success"]["rate"], "cr": ev["crash"]["rate"]})
            if rec["reached_s"] is None and ev["success"]["rate"] >= TARGET_SR:
                rec["reached_s"], rec["reached_steps"] = rec["train_s"], side.env_steps
            print(f"{rec['name']:>26}: {side.env_steps:>9,} steps {rec['train_s']:7.0f} s "
                  f"SR {ev['success']['rate']:.2f} CR {ev['crash']['rate']:.2f}", flush=True)
    for side, rec in zip(sides, record, strict=True):
        ev = evaluate(side, final_env, FINAL_EPISODES, FINAL_SEED)
        rec.update(env_steps=side.env_steps, steps_per_s=side.env_steps / rec["train_s"],
                   final=ev, best_sr=max(c["sr"] for c in rec["curve"]),
                   hyperparameters=side.hyperparameters())
    return {"algo": algo, "steps": steps, "eval_every": eval_every, "seed": seed,
            "date": f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC", "host": platform.node(),
            "torch": torch.__version__, "sides": record}


def _pct(r: dict[str, Any]) -> str:
    return f"{100 * r['rate']:.1f} [{100 * r['low']:.1f}, {100 * r['high']:.1f}]"


def _reached(rec: dict[str, Any]) -> str:
    if rec["reached_s"] is None:
        return f"not reached (best {100 * rec['best_sr']:.0f}%)"
    return f"{rec['reached_s']:.0f} s ({rec['reached_steps']:,} steps)"


def first_reached(curve: list[dict[str, Any]], sr: float) -> dict[str, Any] | None:
    """The first evaluation point at or above ``sr``."""
    return next((c for c in curve if c["sr"] >= sr - 1e-12), None)


def write_table(parts: list[dict[str, Any]], out: Path) -> str:
    import os

    lines = [
        "# uavflow against Stable-Baselines3 / sb3-contrib", "",
        f"Machine: {platform.node()}, {os.cpu_count()} CPUs (shared by several users: times are "
        "noisy); 1 torch thread on both sides. See the docstring of `benchmarks/peers.py` for "
        "the protocol. SR/CR: final policy, 1000 held-out episodes (Wilson 95%); time to "
        f"{100 * TARGET_SR:.0f}%: training wall time (evaluations excluded) until a "
        f"{EVAL_EPISODES}-episode held-out evaluation first reached it. Hyperparameters: our "
        "`default` presets on both sides (per side in "
        "`benchmarks/results/peers/<pair>-s<seed>.json`); "
        "the architectural differences SB3 cannot express are listed in the script.", "",
        "| pair | side | env steps | steps/s | time to 95% SR | final SR % | final CR % |",
        "|---|---|---:|---:|---|---|---|",
    ]
    ratios = []
    for part in parts:
        ours, theirs = part["sides"]
        for rec in (ours, theirs):
            lines.append(f"| {part['algo']} | {rec['name']} | {rec['env_steps']:,} | "
                         f"{rec['steps_per_s']:,.0f} | {_reached(rec)} | "
                         f"{_pct(rec['final']['success'])} | {_pct(rec['final']['crash'])} |")
        if ours["reached_s"] and theirs["reached_s"]:
            time_ratio = f"{theirs['reached_s'] / ours['reached_s']:.1f}x sooner"
        elif ours["reached_s"]:
            time_ratio = (f">= {theirs['train_s'] / ours['reached_s']:.1f}x sooner (theirs not "
                          f"within {theirs['train_s']:.0f} s)")
        elif theirs["reached_s"]:
            time_ratio = "theirs reached 95%, ours did not"
        else:
            time_ratio = "neither side reached 95%"
        sr_ratio = ours["final"]["success"]["rate"] / max(theirs["final"]["success"]["rate"],
                                                          1e-9)
        # The highest success rate both sides reached: time to it, where 95% was not.
        common = min(ours["best_sr"], theirs["best_sr"])
        a, b = first_reached(ours["curve"], common), first_reached(theirs["curve"], common)
        common_txt = (f"{100 * common:.0f}%: {a['train_s']:.0f} s vs {b['train_s']:.0f} s = "
                      f"{b['train_s'] / max(a['train_s'], 1e-9):.1f}x sooner")
        ratios.append(
            f"| {part['algo']} vs {theirs['name']} | "
            f"{ours['steps_per_s'] / theirs['steps_per_s']:.1f} | {time_ratio} | {common_txt} | "
            f"{sr_ratio:.2f} | {part['date']}, seed {part['seed']}, {part['steps']:,} steps"
            f"{', commit ' + part['commit'] if part.get('commit') else ''} |")
    lines += ["", "## Ratios ours / theirs", "",
              "| pair | steps/s | wall time to 95% SR | wall time to the best SR both reached "
              "| final SR | run |",
              "|---|---:|---|---|---:|---|",
              *ratios, "", "## Commands", "", "```"]
    lines += [p["command"] for p in parts if "command" in p]
    lines += ["```", ""]
    text = "\n".join(lines)
    from uavflow.io import atomic_write_text

    atomic_write_text(out, text)
    return text


def _commit() -> str:
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main() -> None:
    import sys

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", nargs="+", choices=list(PAIRS), default=list(PAIRS))
    parser.add_argument("--steps", type=int, default=1_000_000, help="env steps per side")
    parser.add_argument("--eval-every", type=int, default=None,
                        help="env steps between evaluations (default: 25,600 for PPO, "
                             "20,000 for TD3: our agents' evaluation cadence)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--parts", type=Path, default=RESULTS / "peers")
    parser.add_argument("--out", type=Path, default=RESULTS / "peers.md")
    parser.add_argument("--table-only", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from uavflow.io import atomic_write_json

    if not args.table_only:
        for algo in args.pairs:
            every = args.eval_every or (20_000 if algo == "td3" else 25_600)
            part = run_pair(algo, args.steps, every, args.seed)
            part["commit"] = _commit()
            part["command"] = " ".join([".venv/bin/python", *sys.argv[:1], "--pairs", algo,
                                        "--steps", str(args.steps), "--seed", str(args.seed)])
            atomic_write_json(args.parts / f"{algo}-s{args.seed}.json", part)
    # One part per (pair, seed), in pair order, then by seed.
    found = [json.loads(f.read_text()) for f in args.parts.glob("*-s*.json")]
    parts = sorted((p for p in found if p["algo"] in PAIRS),
                   key=lambda p: (list(PAIRS).index(p["algo"]), p["seed"]))
    print(write_table(parts, args.out))


if __name__ == "__main__":
    main()
