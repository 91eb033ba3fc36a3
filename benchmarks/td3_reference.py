"""The TD3 agent as it was before issue 14 (two nn.Sequential critics, autograd, torch.optim
Adam, numpy replay), kept only to compare the fast agent against: numerics
(tests/test_td3_speed.py), learning curves and speed (``--compare``).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/td3_reference.py --seeds 0 1 2 --steps 30000

trains the old and the new agent side by side on the ``default`` presets (agent and env) and
prints the final rolling success rate and return of each.
"""

from __future__ import annotations

import argparse
import copy
import time

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from uavflow.agents.base import Agent, Policy
from uavflow.agents.config import TD3Config
from uavflow.agents.rollout import summarize


def mlp(sizes: list[int], out_act: nn.Module | None = None) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    if out_act is not None:
        layers.append(out_act)
    return nn.Sequential(*layers)


class TwinCritic(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.q1 = mlp([obs_dim + act_dim, *hidden, 1])
        self.q2 = mlp([obs_dim + act_dim, *hidden, 1])

    def forward(self, obs: torch.Tensor, action: torch.Tensor):
        x = torch.cat([obs, action], -1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


class NumpyReplay:
    """The old numpy ring buffer."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros((capacity, act_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.terminated = np.zeros(capacity, np.float32)
        self.pos = 0
        self.size = 0

    def add(self, obs, action, reward, next_obs, terminated) -> None:
        n = len(obs)
        idx = (self.pos + np.arange(n)) % self.capacity
        self.obs[idx] = obs
        self.action[idx] = action
        self.reward[idx] = reward
        self.next_obs[idx] = next_obs
        self.terminated[idx] = terminated
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, rng: np.random.Generator, batch_size: int) -> tuple[np.ndarray, ...]:
        idx = rng.integers(0, self.size, batch_size)
        return (self.obs[idx], self.action[idx], self.reward[idx], self.next_obs[idx],
                self.terminated[idx])


class OldTD3Agent(Agent):
    """Training only (no checkpoints): the pre-issue-14 collection and update."""

    algo = "td3"

    def __init__(self, config: TD3Config, env: gym.vector.VectorEnv, seed: int) -> None:
        self._bind(config, env, seed)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.actor = mlp([self.obs_dim, *config.hidden, self.act_dim], nn.Tanh())
            self.critic = TwinCritic(self.obs_dim, self.act_dim, config.hidden)
        self.actor_target = _frozen_copy(self.actor)
        self.critic_target = _frozen_copy(self.critic)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.lr_actor, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=config.lr_critic,
                                           fused=True)
        self.replay = NumpyReplay(config.buffer_size, self.obs_dim, self.act_dim)
        self.updates = 0
        self.update_debt = 0.0

    @property
    def steps_per_iteration(self) -> int:
        return self.config.iteration_steps

    def _policy_step(self, obs, prev_action, prev_reward, state, episode_start):
        mean = self.actor(obs)
        return mean, torch.full_like(mean, self.config.exploration_noise), None

    def policy(self, seed: int = 0) -> Policy:
        return Policy(self._policy_step, self.normalizer, self.scaler, self.config.reward_scale,
                      seed=seed)

    def train_iteration(self) -> dict[str, float]:
        cfg, n = self.config, self.config.num_envs
        obs = self.collector.reset(int(self.np_rng.integers(2**31 - 1)))
        sums = {"critic_loss": 0.0, "actor_loss": 0.0, "q_mean": 0.0}
        counts = {"critic": 0, "actor": 0}
        for _ in range(cfg.iteration_steps // n):
            self.normalizer.update(obs)
            if self.env_steps < cfg.learning_starts:
                unit = torch.rand((n, self.act_dim), generator=self.gen) * 2.0 - 1.0
            else:
                with torch.no_grad():
                    unit = self.actor(torch.from_numpy(self.normalizer(obs)))
                noise = torch.randn(unit.shape, generator=self.gen) * cfg.exploration_noise
                unit = (unit + noise).clamp(-1.0, 1.0)
            unit_np = unit.numpy()
            res = self.collector.step(self.scaler(unit_np))
            v = res.valid
            self.replay.add(obs[v], unit_np[v], res.reward[v] * cfg.reward_scale, res.obs[v],
                            res.terminated[v])
            self.env_steps += n
            obs = res.obs
            if self.env_steps >= cfg.learning_starts and self.replay.size >= cfg.batch_size:
                self.update_debt += n * cfg.updates_per_step
                while self.update_debt >= 1.0:
                    self.update_debt -= 1.0
                    self._update(sums, counts)
        self.iteration += 1
        episodes = self.collector.pop_episodes()
        self.window.extend(episodes)
        losses = {"critic_loss": sums["critic_loss"] / max(counts["critic"], 1),
                  "q_mean": sums["q_mean"] / max(counts["critic"], 1),
                  "actor_loss": sums["actor_loss"] / max(counts["actor"], 1),
                  "updates": float(self.updates)}
        return {"iteration": self.iteration, "env_steps": self.env_steps,
                **summarize(episodes, self.names), **self.window.stats(), **losses}

    def _update(self, sums: dict[str, float], counts: dict[str, int]) -> None:
        cfg = self.config
        o, a, r, o2, term = self.replay.sample(self.np_rng, cfg.batch_size)
        o, o2 = torch.from_numpy(self.normalizer(o)), torch.from_numpy(self.normalizer(o2))
        a, r, term = torch.from_numpy(a), torch.from_numpy(r), torch.from_numpy(term)
        with torch.no_grad():
            noise = torch.randn(a.shape, generator=self.gen) * cfg.target_noise
            a2 = (self.actor_target(o2) + noise.clamp(-cfg.target_noise_clip,
                                                      cfg.target_noise_clip)).clamp(-1.0, 1.0)
            q1_t, q2_t = self.critic_target(o2, a2)
            target = r + cfg.gamma * (1.0 - term) * torch.min(q1_t, q2_t)
        q1, q2 = self.critic(o, a)
        critic_loss = ((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        self.updates += 1
        sums["critic_loss"] += critic_loss.item()
        sums["q_mean"] += q1.detach().mean().item()
        counts["critic"] += 1
        if self.updates % cfg.policy_delay == 0:
            q1_pi, _ = self.critic(o, self.actor(o))
            actor_loss = -q1_pi.mean()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            with torch.no_grad():
                for net, tgt in ((self.actor, self.actor_target),
                                 (self.critic, self.critic_target)):
                    torch._foreach_lerp_(list(tgt.parameters()), list(net.parameters()), cfg.tau)
            sums["actor_loss"] += actor_loss.item()
            counts["actor"] += 1


def _frozen_copy(net: nn.Module) -> nn.Module:
    target = copy.deepcopy(net)
    for p in target.parameters():
        p.requires_grad_(False)
    return target


def compare(seeds: list[int], steps: int, eval_episodes: int = 200) -> list[dict]:
    """Old and new agent, ``default`` presets, per seed: final rolling SR/return (training
    episodes) and deterministic SR/return on ``eval_episodes`` held-out episodes."""
    from uavflow.agents import TD3Agent
    from uavflow.envs import EnvConfig, UrbanFlowVectorEnv
    from uavflow.evaluate.runner import evaluate_policy
    from uavflow.flow.builtin import default_flow_path
    from uavflow.flow.dataset import open_flow

    flow, heldout = open_flow(default_flow_path("train")), open_flow(default_flow_path("heldout"))
    env_config = EnvConfig.preset("default").model_copy(update={"flow_speed": flow.v_ref})
    config = TD3Config.preset("default")
    rows = []
    for seed in seeds:
        for name, cls in (("old", OldTD3Agent), ("new", TD3Agent)):
            torch.manual_seed(seed)
            agent = cls(config, UrbanFlowVectorEnv(config.num_envs, flow, env_config), seed)
            t0 = time.perf_counter()
            while agent.env_steps < steps:
                metrics = agent.train_iteration()
            wall = time.perf_counter() - t0
            ev = evaluate_policy(agent.policy(), UrbanFlowVectorEnv(100, heldout, env_config),
                                 eval_episodes, seed=0)
            rows.append({"impl": name, "seed": seed, "env_steps": agent.env_steps,
                         "rolling_sr": metrics["rolling_success_rate"],
                         "rolling_return": metrics["rolling_return_mean"],
                         "eval_sr": ev["success_rate"], "eval_return": ev["return_mean"],
                         "wall_s": wall})
            print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=30_000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = compare(args.seeds, args.steps)
    print("| impl | " + " | ".join(f"seed {s}" for s in args.seeds) + " |")
    for name in ("old", "new"):
        cells = [f"SR {r['eval_sr']:.0%} / R {r['eval_return']:.1f} (rolling "
                 f"{r['rolling_sr']:.0%}), {r['wall_s']:.0f} s" for r in rows if r["impl"] == name]
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
