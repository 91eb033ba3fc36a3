"""GAE for the on-policy agents and the replay buffer for TD3."""

from __future__ import annotations

import numpy as np

from uavflow.agents.normalizer import as_numpy


def compute_gae(
    rewards: np.ndarray,
    values: np.ndarray,
    last_value: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    valid: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Advantages and returns over a (T, N) rollout of the raw NEXT_STEP stream.

    ``values[t]`` is V(obs_t); the value of the obs returned by step t is ``values[t + 1]``
    (``last_value`` after the last step). For an episode's last step that obs is the true final
    obs, so a truncated (timeout) step bootstraps from it and only ``terminated`` zeroes the
    bootstrap. Invalid (autoreset) steps cut the recursion; their entries are meaningless.
    """
    next_values = np.concatenate([values[1:], last_value[None]], 0)
    delta = rewards + gamma * next_values * (1.0 - terminated) - values
    chain = (valid & ~(terminated | truncated)).astype(np.float64)
    adv = np.zeros_like(values, dtype=np.float64)
    running = np.zeros(values.shape[1], dtype=np.float64)
    for t in range(values.shape[0] - 1, -1, -1):
        running = delta[t] + gamma * lam * chain[t] * running
        adv[t] = running
    return adv, adv + values


class ReplayBuffer:
    """Ring buffer of transitions (raw observations; the agent normalises when sampling)."""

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
        """Add a batch of transitions (first axis = transition)."""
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

    _FIELDS = ("obs", "next_obs", "action", "reward", "terminated")

    def state_dict(self) -> dict:
        """The filled part only (in storage order) plus the write position."""
        state = {name: getattr(self, name)[: self.size].copy() for name in self._FIELDS}
        state.update(pos=self.pos, size=self.size, capacity=self.capacity)
        return state

    def load_state_dict(self, state: dict) -> None:
        if int(state["capacity"]) != self.capacity:
            raise ValueError(f"replay capacity {state['capacity']} != {self.capacity}")
        self.size, self.pos = int(state["size"]), int(state["pos"])
        for name in self._FIELDS:
            getattr(self, name)[: self.size] = as_numpy(state[name])
