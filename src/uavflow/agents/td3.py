"""TD3 (Fujimoto et al. 2018) with the paper's networks.

Actor: obs -> 256-128-64-32 ReLU -> 2, tanh (unit actions, scaled to the env's bounds by
:class:`ActionScaler`). Twin critics: concat(obs, unit action) -> 256-128-64-32 ReLU -> 1.
Clipped double-Q targets with target-policy smoothing, delayed actor and target updates,
Gaussian exploration noise, uniform random actions for the first ``learning_starts`` steps.
Timeouts are not terminal: the target bootstraps from the true final obs.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch
from torch import nn

from uavflow.agents.base import (
    Agent,
    Policy,
    load_rng_state,
    rng_state,
)
from uavflow.agents.buffers import ReplayBuffer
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


class TD3Agent(Agent):
    """TD3 over a NEXT_STEP-autoreset vector env (each iteration starts from a seeded reset)."""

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
        self.replay = ReplayBuffer(config.buffer_size, self.obs_dim, self.act_dim)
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

    def spaces(self) -> dict[str, Any]:
        return {"obs_dim": self.obs_dim, "act_low": self.scaler.low.tolist(),
                "act_high": self.scaler.high.tolist()}

    def state_dict(self, replay: bool = True) -> dict[str, Any]:
        state = {"algo": self.algo, "actor": self.actor.state_dict(),
                 "critic": self.critic.state_dict(),
                 "actor_target": self.actor_target.state_dict(),
                 "critic_target": self.critic_target.state_dict(),
                 "actor_opt": self.actor_opt.state_dict(),
                 "critic_opt": self.critic_opt.state_dict(),
                 "normalizer": self.normalizer.state_dict(),
                 "rng": rng_state(self.gen, self.np_rng), "window": self.window.state_dict(),
                 "env_steps": self.env_steps, "iteration": self.iteration,
                 "updates": self.updates, "update_debt": self.update_debt,
                 "spaces": self.spaces()}
        if replay:
            state["replay"] = self.replay.state_dict()
        return state

    def load_policy_state(self, state: dict[str, Any]) -> None:
        """Only what acting needs: the actor and the normaliser."""
        if state["algo"] != self.algo:
            raise ValueError(f"checkpoint is for {state['algo']}, not {self.algo}")
        self.actor.load_state_dict(state["actor"])
        self.normalizer.load_state_dict(state["normalizer"])

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["algo"] != self.algo:
            raise ValueError(f"checkpoint is for {state['algo']}, not {self.algo}")
        for name in ("actor", "critic", "actor_target", "critic_target", "actor_opt",
                     "critic_opt", "normalizer", "window"):
            getattr(self, name).load_state_dict(state[name])
        load_rng_state(state["rng"], self.gen, self.np_rng)
        if "replay" in state:
            self.replay.load_state_dict(state["replay"])
        self.env_steps, self.iteration = int(state["env_steps"]), int(state["iteration"])
        self.updates, self.update_debt = int(state["updates"]), float(state["update_debt"])


def _frozen_copy(net: nn.Module) -> nn.Module:
    import copy

    target = copy.deepcopy(net)
    for p in target.parameters():
        p.requires_grad_(False)
    return target
