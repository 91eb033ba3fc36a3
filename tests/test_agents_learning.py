"""Each agent learns the urban env's easy variant; only the LSTM solves the memory task."""

from __future__ import annotations

import pytest
import torch

from tests.fixture_envs import MemoryEnv, easy_urban_env
from uavflow.agents import PPOConfig, PPOLSTMConfig, TD3Config, evaluate, make_agent

# The `default` presets' learning settings, with fewer envs so the test fits in seconds.
PPO_EASY = {"num_envs": 16, "rollout_steps": 40, "minibatch_size": 160, "epochs": 8,
            "lr": 1e-3, "reward_scale": 0.1, "entropy_coef": 0.001}
EASY = {
    "ppo": (PPOConfig(**PPO_EASY), 20_000),
    "ppo-lstm": (PPOLSTMConfig(**PPO_EASY, chunk_len=40), 20_000),
    # The actor's paper learning rate 1e-4 needs ~3x the steps; 1e-3 keeps the test short.
    "td3": (TD3Config(num_envs=8, iteration_steps=2000, learning_starts=2000, batch_size=128,
                      updates_per_step=0.25, reward_scale=0.1, lr_actor=1e-3), 6_000),
}
MEMORY = {"num_envs": 64, "rollout_steps": 28, "minibatch_size": 448, "epochs": 8, "lr": 2e-3,
          "init_std": 0.3, "max_grad_norm": 1.0}


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize("algo", list(EASY))
def test_each_agent_exceeds_90_percent_on_the_easy_variant(algo):
    config, steps = EASY[algo]
    agent = make_agent(config, easy_urban_env(config.num_envs), seed=0)
    before = evaluate(agent.policy(), easy_urban_env(100), episodes=200, seed=10_000)
    agent.learn(steps)
    after = evaluate(agent.policy(), easy_urban_env(100), episodes=200, seed=10_000)
    assert after["success_rate"] > 0.9, (before, after)
    assert after["success_rate"] > before["success_rate"] + 0.1


def test_memory_task_needs_the_lstm():
    """The bearing is seen only at the first step: PPO+LSTM succeeds, PPO cannot."""
    results = {}
    for name, config in (("ppo-lstm", PPOLSTMConfig(**MEMORY, chunk_len=28)),
                         ("ppo", PPOConfig(**MEMORY))):
        agent = make_agent(config, MemoryEnv(config.num_envs, seed=0), seed=0)
        agent.learn(45_000)
        results[name] = evaluate(agent.policy(), MemoryEnv(100, seed=1), 200, seed=77)
    assert results["ppo-lstm"]["success_rate"] > 0.9, results
    assert results["ppo"]["success_rate"] < 0.3, results
