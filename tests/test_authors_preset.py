"""The `authors` agent preset: the authors' optimisation, and the two mechanisms it needs
(batches of complete episodes, a value-head learning rate)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.fixture_envs import ReachEnv
from tests.tiny_run import flow_file
from uavflow.agents import agent_preset, make_agent
from uavflow.agents.config import AUTHORS_DIFFERENCES, AUTHORS_REMAINING
from uavflow.errors import ConfigError


@pytest.mark.parametrize("algo", ["ppo-lstm", "ppo"])
def test_the_authors_schedule_point_by_point(algo):
    cfg, paper = agent_preset(algo, "authors"), agent_preset(algo, "paper")
    # 4 epochs x 30 SGD steps x 2 minibatches of 128 episodes: 240 gradient steps per batch.
    assert cfg.epochs * cfg.steps_per_update // cfg.minibatch_size == 240
    assert (cfg.num_envs, cfg.rollout_steps, cfg.minibatch_size) == (256, 80, 128 * 80)
    assert (cfg.lr, cfg.lr_value, cfg.entropy_coef, cfg.max_grad_norm) == (1e-4, 1e-3, 0.01, 1.0)
    assert not cfg.normalize_advantages and cfg.complete_episodes
    changed = {k for k in type(cfg).model_fields if getattr(cfg, k) != getattr(paper, k)}
    assert changed == set(AUTHORS_DIFFERENCES[algo])
    assert AUTHORS_REMAINING  # every remaining difference is stated


def test_td3s_authors_schedule_is_the_papers_table():
    assert agent_preset("td3", "authors") == agent_preset("td3", "paper")


def test_the_value_head_learns_at_its_own_rate():
    env = ReachEnv(8)
    cfg = agent_preset("ppo", "authors").model_copy(
        update={"num_envs": 8, "rollout_steps": 40, "minibatch_size": 160})
    agent = make_agent(cfg, env, seed=0)
    groups = agent.optimizer.param_groups
    assert [g["lr"] for g in groups] == [1e-4, 1e-3]
    value = {id(p) for p in agent.net.heads.value.parameters()}
    assert {id(p) for p in groups[1]["params"]} == value
    assert len(groups[0]["params"]) + len(groups[1]["params"]) == len(agent._params)
    plain = make_agent(cfg.model_copy(update={"lr_value": None}), ReachEnv(8), seed=0)
    assert len(plain.optimizer.param_groups) == 1


@pytest.mark.parametrize("algo", ["ppo", "ppo-lstm"])
def test_complete_episodes_keep_each_sub_envs_first_episode_only(algo):
    n, T = 16, 40  # ReachEnv's episodes last at most 40 steps: each fits in the rollout
    base = agent_preset(algo, "default").model_copy(
        update={"num_envs": n, "rollout_steps": T, "minibatch_size": 4 * T,
                **({"chunk_len": T} if algo == "ppo-lstm" else {})})
    full = make_agent(base, ReachEnv(n), seed=3)._collect()
    done = make_agent(base.model_copy(update={"complete_episodes": True}), ReachEnv(n),
                      seed=3)._collect()
    for key in ("obs", "action", "adv", "ret"):  # the same rollout, only masked
        np.testing.assert_array_equal(full[key], done[key])
    valid = done["valid"]
    for i in range(n):
        # Only NEXT_STEP autoreset steps are invalid in the full rollout: the first comes
        # right after the first episode's last step. Complete episodes keep 0 .. that step.
        resets = np.flatnonzero(~full["valid"][:, i])
        first = int(resets[0]) if resets.size else T
        assert np.array_equal(np.flatnonzero(valid[:, i]), np.arange(first))
    assert (valid.sum(0) < full["valid"].sum(0)).any()  # some sub-envs flew a second episode


def test_complete_episodes_must_fit_in_a_rollout(tmp_path):
    from uavflow.runs import prepare

    path = flow_file(tmp_path)
    spec = {"algo": "ppo", "preset": "authors", "flow": str(path),
            "agent": {"num_envs": 8, "rollout_steps": 40, "minibatch_size": 320}}
    with pytest.raises(ConfigError, match="complete_episodes needs agent.rollout_steps >= "
                                          "env.max_steps"):
        prepare(spec)
    spec["env"] = {"max_steps": 40}
    assert prepare(spec).config.agent.complete_episodes


def test_an_unknown_preset_names_the_three():
    from uavflow.runs import prepare

    with pytest.raises(ConfigError, match="paper, default, authors"):
        prepare({"algo": "ppo", "preset": "fast"})


def test_an_authors_update_runs_and_is_deterministic():
    cfg = agent_preset("ppo-lstm", "authors").model_copy(
        update={"num_envs": 8, "rollout_steps": 40, "minibatch_size": 160, "chunk_len": 40,
                "epochs": 3})
    a, b = (make_agent(cfg, ReachEnv(8), seed=5) for _ in range(2))
    ma, mb = a.train_iteration(), b.train_iteration()
    assert ma == mb
    for pa, pb in zip(a.net.parameters(), b.net.parameters(), strict=True):
        assert torch.equal(pa, pb)


def test_target_kl_stops_the_epochs_early():
    cfg = agent_preset("ppo", "default").model_copy(
        update={"num_envs": 8, "rollout_steps": 40, "minibatch_size": 80, "epochs": 6})
    free = make_agent(cfg, ReachEnv(8), seed=1).train_iteration()
    assert "epochs" not in free
    tight = make_agent(cfg.model_copy(update={"target_kl": 1e-12}), ReachEnv(8),
                       seed=1).train_iteration()
    loose = make_agent(cfg.model_copy(update={"target_kl": 1e3}), ReachEnv(8),
                       seed=1).train_iteration()
    assert tight["epochs"] == 1.0 and loose["epochs"] == 6.0
    # A bound never reached changes nothing but the extra column.
    assert {k: v for k, v in loose.items() if k != "epochs"} == free
