"""PPO+LSTM exactly as the paper's network.

obs -> FC 64 tanh -> FC 32 tanh -> LSTM 16, whose input is the 32 features plus the previous
action (unit scale, as executed) and the previous (scaled) reward -> linear heads for mean and
std (softplus) of each action and the value. One network for actor and critic. With ``skip``
the heads read the 32 features beside the 16 LSTM outputs.

Training uses fixed-length chunks of ``chunk_len`` steps cut from the (T, N) rollout, each with
the LSTM state stored when it was collected; inside a chunk the state and the previous
action/reward are zeroed where an episode starts (masks), and autoreset steps are masked out
of the loss. Every minibatch holds the same number of chunks. The input projection of all
steps is one matrix product; the recurrence runs in :mod:`uavflow.agents.lstm_kernel`.
"""

from __future__ import annotations

import torch
from torch import nn

from uavflow.agents.config import PPOLSTMConfig
from uavflow.agents.lstm_kernel import lstm_steps, masked_lstm
from uavflow.agents.ppo import GaussianHeads, PPOAgent, Trunk


class ActorCriticLSTM(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, config: PPOLSTMConfig) -> None:
        super().__init__()
        self.trunk = Trunk(obs_dim, config.hidden)
        self.cell = nn.LSTMCell(config.hidden[1] + act_dim + 1, config.lstm_hidden)
        head_in = config.lstm_hidden + (config.hidden[1] if config.skip else 0)
        self.heads = GaussianHeads(head_in, act_dim, config.init_std, config.min_std)
        self.hidden_size = config.lstm_hidden
        self.skip = config.skip

    def _project(self, obs, prev_action, prev_reward) -> tuple[torch.Tensor, torch.Tensor]:
        feats = self.trunk(obs)
        x = torch.cat([feats, prev_action, prev_reward.unsqueeze(-1)], -1)
        xproj = nn.functional.linear(x, self.cell.weight_ih,
                                     self.cell.bias_ih + self.cell.bias_hh)
        return feats, xproj

    def _heads(self, feats: torch.Tensor, hs: torch.Tensor):
        return self.heads(torch.cat([feats, hs], -1) if self.skip else hs)

    @torch.no_grad()
    def step(self, obs, prev_action, prev_reward, h, c, keep):
        """One step for a batch of envs (state zeroed where ``keep`` is 0): mean, std, value,
        h, c."""
        feats, xproj = self._project(obs, prev_action, prev_reward)
        hs, h, c = lstm_steps(xproj.unsqueeze(1), h, c, keep.unsqueeze(1), self.cell.weight_hh)
        mean, std, value = self._heads(feats, hs[:, 0])
        return mean, std, value, h, c

    def sequence(self, obs, prev_action, prev_reward, start, h, c):
        """Chunks (B, L, ...) from states (h, c) (B, H); ``start`` (B, L) zeroes the state."""
        feats, xproj = self._project(obs, prev_action, prev_reward)
        hs = masked_lstm(xproj, h, c, (~start).to(xproj.dtype), self.cell.weight_hh)
        return self._heads(feats, hs)


class PPOLSTMAgent(PPOAgent):
    """PPO+LSTM over a NEXT_STEP-autoreset vector env."""

    algo = "ppo-lstm"
    config: PPOLSTMConfig

    def _make_net(self) -> nn.Module:
        return ActorCriticLSTM(self.obs_dim, self.act_dim, self.config)

    def _init_state(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        hs = self.config.lstm_hidden
        return torch.zeros(n, hs), torch.zeros(n, hs)

    def _policy_step(self, obs, prev_action, prev_reward, state, episode_start):
        h, c = state
        mean, std, _v, h, c = self.net.step(obs, prev_action, prev_reward, h, c,
                                            (~episode_start).float())
        return mean, std, (h, c)

    def policy(self, seed: int = 0):
        from uavflow.agents.base import Policy

        return Policy(self._policy_step, self.normalizer, self.scaler, self.config.reward_scale,
                      init_state=self._init_state, seed=seed)

    def _start_rollout(self) -> None:
        cfg, n = self.config, self.config.num_envs
        self._h, self._c = self._init_state(n)
        self._prev_a = torch.zeros(n, self.act_dim)
        self._prev_r = torch.zeros(n)
        chunks = cfg.rollout_steps // cfg.chunk_len
        self._h0 = torch.zeros(chunks, n, cfg.lstm_hidden)
        self._c0 = torch.zeros(chunks, n, cfg.lstm_hidden)
        self._prev_a_buf = torch.zeros(cfg.rollout_steps, n, self.act_dim)
        self._prev_r_buf = torch.zeros(cfg.rollout_steps, n)

    def _rollout_step(self, obs: torch.Tensor, t: int):
        cfg = self.config
        start = torch.from_numpy(self.collector.episode_start)
        if t < cfg.rollout_steps:
            if t % cfg.chunk_len == 0:
                self._h0[t // cfg.chunk_len] = self._h
                self._c0[t // cfg.chunk_len] = self._c
        keep = (~start).float()
        self._prev_a = self._prev_a * keep.unsqueeze(-1)
        self._prev_r = self._prev_r * keep
        if t < cfg.rollout_steps:
            self._prev_a_buf[t] = self._prev_a
            self._prev_r_buf[t] = self._prev_r
        mean, std, value, self._h, self._c = self.net.step(
            obs, self._prev_a, self._prev_r, self._h, self._c, keep
        )
        return mean, std, value

    def _after_step(self, action: torch.Tensor, scaled_reward) -> None:
        self._prev_a = action.clamp(-1.0, 1.0)
        self._prev_r = torch.as_tensor(scaled_reward, dtype=torch.float32)

    def _to_batch(self, data):
        """Chunk-major tensors (C, L, ...), chunk c = k * num_envs + env."""
        cfg = self.config
        T, n, L = cfg.rollout_steps, cfg.num_envs, cfg.chunk_len
        data = {**data, "prev_action": self._prev_a_buf.numpy(),
                "prev_reward": self._prev_r_buf.numpy()}
        batch = {}
        for k, v in data.items():
            t = torch.from_numpy(v).reshape(T // L, L, n, *v.shape[2:]).transpose(1, 2)
            batch[k] = t.reshape(T // L * n, L, *v.shape[2:])
        batch["valid"] = batch["valid"].float()
        batch["h0"] = self._h0.reshape(-1, cfg.lstm_hidden)
        batch["c0"] = self._c0.reshape(-1, cfg.lstm_hidden)
        return batch

    def _minibatches(self) -> tuple[int, int]:
        cfg = self.config
        return cfg.steps_per_update // cfg.chunk_len, cfg.minibatch_size // cfg.chunk_len

    def _evaluate_minibatch(self, batch, idx):
        mean, std, value = self.net.sequence(
            batch["obs"][idx], batch["prev_action"][idx], batch["prev_reward"][idx],
            batch["start"][idx], batch["h0"][idx], batch["c0"][idx],
        )
        return mean, std, value, idx
