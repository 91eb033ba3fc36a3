"""The authors' agent presets: `authors-text` (issue 13's reading; `authors` is its old name)
and `authors-code` (their training script, issue 27), and the mechanisms they need: batches
of complete episodes, a value-head learning rate, the authors' GAE indexing and padding, the
padded loss and gymnasium's observation normaliser."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from tests.bench_helpers import load_benchmark
from tests.fixture_envs import ReachEnv
from tests.tiny_run import flow_file
from uavflow.agents import agent_preset, make_agent
from uavflow.agents.base import gaussian_logp
from uavflow.agents.buffers import authors_pad_leak, compute_gae
from uavflow.agents.config import AUTHORS_CODE, AUTHORS_TEXT, PPOLSTMConfig
from uavflow.agents.normalizer import RunningNormalizer
from uavflow.agents.ppo_loss import PPOCoefficients, ppo_loss
from uavflow.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "benchmarks/results/paper_task_authors"


@pytest.mark.parametrize("algo", ["ppo-lstm", "ppo"])
def test_the_authors_text_schedule_point_by_point(algo):
    cfg, paper = agent_preset(algo, "authors-text"), agent_preset(algo, "paper")
    # 4 epochs x 30 SGD steps x 2 minibatches of 128 episodes: 240 gradient steps per batch.
    assert cfg.epochs * cfg.steps_per_update // cfg.minibatch_size == 240
    assert (cfg.num_envs, cfg.rollout_steps, cfg.minibatch_size) == (256, 80, 128 * 80)
    assert (cfg.lr, cfg.lr_value, cfg.entropy_coef, cfg.max_grad_norm) == (1e-4, 1e-3, 0.01, 1.0)
    assert not cfg.normalize_advantages and cfg.complete_episodes
    changed = {k for k in type(cfg).model_fields if getattr(cfg, k) != getattr(paper, k)}
    assert changed == set(AUTHORS_TEXT[algo])
    assert agent_preset(algo, "authors") == cfg  # the old name


@pytest.mark.parametrize("algo", ["ppo-lstm", "ppo", "td3"])
def test_committed_authors_runs_still_load_as_the_renamed_preset(algo):
    from uavflow.runs import load_run_config

    part = COMMITTED / f"paper_task_authors_{algo.replace('-', '_')}"
    assert '"preset": "authors"' in (part / "sweep.json").read_text()
    for config in sorted(part.glob("runs/*/config.json")):
        assert load_run_config(config).agent == agent_preset(algo, "authors-text"), config


def test_td3s_authors_schedule_is_the_papers_table():
    assert agent_preset("td3", "authors-text") == agent_preset("td3", "paper")


def test_the_authors_code_schedule_point_by_point():
    cfg, paper = agent_preset("ppo-lstm", "authors-code"), agent_preset("ppo-lstm", "paper")
    assert cfg.epochs * cfg.steps_per_update // cfg.minibatch_size == 240
    assert (cfg.lr, cfg.lr_value, cfg.adam_eps, cfg.max_grad_norm) == (1e-4, None, 1e-8, 1.0)
    # their 0.01 multiplies a mean over the 2 action dimensions; ours sums them
    assert cfg.entropy_coef == 0.01 / 2
    assert (cfg.gae_indexing, cfg.gae_pad_leak, cfg.loss_mean, cfg.obs_norm_mode) == (
        "authors", True, "padded", "gymnasium")
    assert (cfg.action_units, cfg.init) == ("env", "torch")
    assert (cfg.gamma, cfg.gae_lambda, cfg.clip, cfg.value_coef) == (0.99, 0.95, 0.2, 0.5)
    assert (cfg.hidden, cfg.lstm_hidden, cfg.skip, cfg.separate_value) == ((64, 32), 16, False,
                                                                           False)
    changed = {k for k in type(cfg).model_fields if getattr(cfg, k) != getattr(paper, k)}
    assert changed == set(AUTHORS_CODE["ppo-lstm"])
    # every new knob is off by default
    for key in ("adam_eps", "gae_indexing", "gae_pad_leak", "loss_mean", "obs_norm_mode",
                "action_units", "init"):
        assert getattr(paper, key) == getattr(agent_preset("ppo-lstm", "default"), key)


def test_authors_code_is_one_adam_on_every_parameter():
    cfg = agent_preset("ppo-lstm", "authors-code").model_copy(
        update={"num_envs": 8, "rollout_steps": 40, "minibatch_size": 160, "chunk_len": 40})
    agent = make_agent(cfg, ReachEnv(8), seed=0)
    (group,) = agent.optimizer.param_groups
    assert (group["lr"], group["eps"]) == (1e-4, 1e-8)
    assert len(group["params"]) == len(list(agent.net.parameters()))
    assert make_agent(agent_preset("ppo", "paper").model_copy(update={
        "num_envs": 8, "rollout_steps": 40, "minibatch_size": 160}), ReachEnv(8)
    ).optimizer.param_groups[0]["eps"] == 1e-5  # today's


def test_authors_code_is_ppo_lstms_only(tmp_path):
    for algo in ("ppo", "td3"):
        with pytest.raises(ConfigError, match="authors-code is for ppo-lstm only"):
            agent_preset(algo, "authors-code")
    # the installed script: one line, exit 2
    uavflow = Path(sys.executable).parent / "uavflow"
    r = subprocess.run([str(uavflow), "train", "--algo", "ppo", "--flow",
                        str(flow_file(tmp_path)), "--runs-dir", str(tmp_path / "runs"),
                        "--set", "preset=authors-code"], capture_output=True, text=True,
                       timeout=300)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith("error:") and "authors-code is for ppo-lstm only" in lines[0]
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


@pytest.mark.parametrize("bad", [{"loss_mean": "padded"}, {"gae_pad_leak": True}])
def test_padding_knobs_need_batches_of_padded_episodes(bad):
    with pytest.raises(ValueError, match="needs complete_episodes"):
        PPOLSTMConfig(**bad)


# -- the authors' GAE ----------------------------------------------------------------------

def _stream():
    """A hand-worked (T=5, N=2) NEXT_STEP stream: sub-env 0 crashes at t=2 (t=3 its autoreset,
    t=4 a new episode, cut by the rollout's end); sub-env 1 times out at t=3."""
    rewards = np.array([[1, 1], [2, 1], [10, 1], [0, 20], [3, 0]], float)
    values = np.array([[4, 2], [5, 2], [6, 2], [7, 2], [8, 5]], float)
    last = np.array([9.0, 9.0])
    term = np.zeros((5, 2), bool)
    trunc = np.zeros((5, 2), bool)
    term[2, 0] = trunc[3, 1] = True
    valid = np.ones((5, 2), bool)
    valid[3, 0] = valid[4, 1] = False
    return rewards, values, last, term, trunc, valid


def test_authors_gae_by_hand():
    g, lam = 0.5, 0.5
    adv, ret = compute_gae(*_stream(), g, lam, authors=True)
    r, v, *_ = _stream()
    # crash: the terminal reward reaches only the last action; the step before it is cut too
    assert adv[2, 0] == 10 - 6
    assert adv[1, 0] == 2 - 5
    assert adv[0, 0] == (1 + g * 5 - 4) + g * lam * (2 - 5)
    assert adv[4, 0] == 3 + g * 9 - 8  # a partial episode bootstraps from the last value
    # timeout: terminal, no bootstrap from the final obs's value (5)
    assert adv[3, 1] == 20 - 2 and adv[2, 1] == 1 - 2
    assert adv[1, 1] == (1 + g * 2 - 2) + g * lam * (1 - 2)
    np.testing.assert_array_equal(ret, adv + v)
    # today's indexing for contrast: the crash's reward reaches t=1, the timeout bootstraps
    std, _ = compute_gae(*_stream(), g, lam)
    assert std[1, 0] == (2 + g * 6 - 5) + g * lam * 4 and std[3, 1] == 20 + g * 5 - 2
    # the pads: sub-env 0's episode (3 steps) is one shorter than the batch's longest (4)
    boot = g * -10 * (1 - 1.5)
    assert authors_pad_leak(np.array([0, 1]), g, lam).tolist() == [
        0.0, boot + g * lam * (1 - 1.5) * boot]
    assert authors_pad_leak(np.array([1]), g, lam)[0] == 2.1875


def authors_gae_restated(rewards, values, dones, gamma, lam):
    """The authors' GAE re-stated from its description: episodes padded to the longest
    (reward and value -10, done 1.5); at step t the bootstrap value and the "done" are step
    t+1's (at the last position, its own), and the recursion runs through the pads."""
    out = np.zeros(rewards.shape)
    n, length = rewards.shape
    for i in range(n):
        gae = 0.0
        for t in reversed(range(length)):
            nxt = t if t == length - 1 else t + 1
            delta = rewards[i, t] + gamma * values[i, nxt] * (1 - dones[i, nxt]) - values[i, t]
            gae = delta + gamma * lam * (1 - dones[i, nxt]) * gae
            out[i, t] = gae
    return out


class _Recording(ReachEnv):
    """ReachEnv that keeps every step's rewards, ends and info."""

    def __init__(self, n: int) -> None:
        super().__init__(n)
        self.log: list[tuple[np.ndarray, np.ndarray]] = []

    def step(self, actions):
        obs, reward, term, trunc, info = super().step(actions)
        self.log.append((np.asarray(reward, float).copy(), np.asarray(term | trunc).copy()))
        return obs, reward, term, trunc, info


@pytest.mark.parametrize("algo", ["ppo-lstm", "ppo"])
def test_a_collected_batch_has_the_authors_gae_and_padding(algo):
    n, T = 16, 40  # ReachEnv: timeouts at 40 steps, successes and out-of-bounds earlier
    cfg = agent_preset(algo, "authors-code" if algo == "ppo-lstm" else "authors-text")
    cfg = cfg.model_copy(update={
        "num_envs": n, "rollout_steps": T, "minibatch_size": 4 * T, "gae_indexing": "authors",
        "gae_pad_leak": True, "loss_mean": "padded", "obs_norm_mode": "gymnasium",
        **({"chunk_len": T} if algo == "ppo-lstm" else {})})
    env = _Recording(n)
    agent = make_agent(cfg, env, seed=4)
    data = agent._collect()
    rewards = np.array([r for r, _ in env.log])
    lengths = data["valid"].sum(0)
    assert lengths.min() < lengths.max()  # some episodes are padded
    L = int(lengths.max())
    pad = np.full((n, L), -10.0)
    r_pad, v_pad, d_pad = pad.copy(), pad.copy(), np.full((n, L), 1.5)
    for i in range(n):
        k = lengths[i]
        ends = np.array([e[i] for _, e in env.log])
        assert ends[k - 1] and not ends[:k - 1].any()  # the first episode: steps 0 .. k-1
        r_pad[i, :k] = rewards[:k, i]
        v_pad[i, :k] = data["value"][:k, i]
        d_pad[i, :k] = 0.0
        d_pad[i, k - 1] = 1.0  # a timeout too: their trainer reads the env's done
    want = authors_gae_restated(r_pad, v_pad, d_pad, cfg.gamma, cfg.gae_lambda)
    for i in range(n):
        k = lengths[i]
        np.testing.assert_allclose(data["adv"][:k, i], want[i, :k], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(data["ret"][:k, i], want[i, :k] + v_pad[i, :k], rtol=1e-5,
                                   atol=1e-5)
    # the loss's positions: every episode padded to the longest
    np.testing.assert_array_equal(data["count"], np.arange(T)[:, None].repeat(n, 1) < L)
    # the normaliser saw each episode's reset obs and steps (its final obs included), no more
    assert agent.normalizer.count == pytest.approx(1e-4 + float((lengths + 1).sum()))


# -- the padded loss -----------------------------------------------------------------------

def authors_loss_restated(mean, std, value, action, logp_old, adv, ret, valid, clip):
    """The authors' loss re-stated from its description, on a (B, L) padded minibatch: the
    log-probabilities and values zeroed at pads, each term a plain mean over all B x L
    positions (the entropy over B x L x A), 0.5 x value - 0.01 x entropy."""
    logp = gaussian_logp(action, mean, std) * valid
    ratio = torch.exp(logp - logp_old)
    policy = -torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv).mean()
    value_loss = ((ret * valid - value * valid) ** 2).mean()
    entropy = torch.distributions.Normal(mean, std).entropy().mean()
    return policy + 0.5 * value_loss - 0.01 * entropy


def test_the_padded_loss_is_the_authors_mean_over_padded_positions():
    g = torch.Generator().manual_seed(2)
    B, L, A = 6, 9, 2
    lengths = torch.tensor([9, 3, 5, 1, 9, 7])
    valid = (torch.arange(L)[None] < lengths[:, None]).float()
    mean = torch.randn(B, L, A, generator=g, requires_grad=True)
    std = (torch.rand(B, L, A, generator=g) * 0.5 + 0.1).requires_grad_()
    value = torch.randn(B, L, generator=g, requires_grad=True)
    action = mean.detach() + std.detach() * torch.randn(B, L, A, generator=g)
    logp_old = gaussian_logp(action, mean.detach(), std.detach()) + 0.3 * torch.randn(
        B, L, generator=g)
    logp_old = torch.where(valid > 0, logp_old, torch.full_like(logp_old, -10.0))  # their pad
    adv = 3 * torch.randn(B, L, generator=g)
    ret = torch.randn(B, L, generator=g)
    want = authors_loss_restated(mean, std, value, action, logp_old, adv, ret, valid, 0.2)
    ref = torch.autograd.grad(want, (mean, std, value))
    metrics, grads = ppo_loss(mean, std, value, action, logp_old, adv, ret, valid,
                              PPOCoefficients(0.2, 0.5, 0.005, False),
                              count=torch.ones(B, L))
    for ours, theirs in zip(grads, ref, strict=True):
        torch.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-7)
    # the loss's value too, but for the pads' policy term, a constant (no gradient) that is
    # left out of ours: zero advantages at the pads make it zero
    with torch.no_grad():
        plain_pads = authors_loss_restated(mean, std, value, action, logp_old, adv * valid, ret,
                                           valid, 0.2)
    assert metrics["loss"] == pytest.approx(float(plain_pads), rel=1e-5)
    # without pads (count = mask) the loss is today's
    plain, _ = ppo_loss(mean, std, value, action, logp_old, adv, ret, valid,
                        PPOCoefficients(0.2, 0.5, 0.005, False))
    same, _ = ppo_loss(mean, std, value, action, logp_old, adv, ret, valid,
                       PPOCoefficients(0.2, 0.5, 0.005, False), count=valid)
    assert plain == same


# -- gymnasium's observation normaliser ------------------------------------------------------

class _Replay(gym.Env):
    """An env whose observations are given rows, one per reset or step."""

    def __init__(self, rows: np.ndarray) -> None:
        self.rows, self.i = rows, 0
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, rows.shape[1:], np.float64)
        self.action_space = gym.spaces.Discrete(1)

    def reset(self, *, seed=None, options=None):
        self.i = 0
        return self.rows[0], {}

    def step(self, action):
        self.i += 1
        return self.rows[self.i], 0.0, False, False, {}


def test_the_gymnasium_normaliser_is_gymnasiums():
    from gymnasium.wrappers import NormalizeObservation

    rows = np.random.default_rng(0).normal(3.0, [1.0, 50.0, 1e-3], (300, 3))
    rows[200, 0] = 1e8  # a ray that misses everything, after 200 that did not
    wrapped = NormalizeObservation(_Replay(rows))
    theirs = [wrapped.reset()[0]] + [wrapped.step(0)[0] for _ in range(len(rows) - 1)]
    norm = RunningNormalizer.gymnasium(3)
    ours = []
    for row in rows:  # as a Policy acts: update with the observation, then normalise it
        norm.update(row[None])
        ours.append(norm(row[None])[0])
    np.testing.assert_allclose(np.array(ours), np.array(theirs, np.float32), rtol=2e-5,
                               atol=1e-6)
    assert np.abs(np.array(ours)).max() > 10  # no clip: ours clips at 10
    np.testing.assert_allclose(norm.var, wrapped.obs_rms.var, rtol=1e-7)
    assert norm.count == pytest.approx(wrapped.obs_rms.count)


@pytest.mark.parametrize("mode", ["ours", "gymnasium"])
def test_evaluation_updates_only_the_gymnasium_normaliser(mode):
    cfg = agent_preset("ppo-lstm", "paper").model_copy(update={
        "num_envs": 8, "rollout_steps": 40, "minibatch_size": 160, "chunk_len": 40,
        "obs_norm_mode": mode})
    agent = make_agent(cfg, ReachEnv(8), seed=0)
    policy = agent.policy()
    before = agent.normalizer.state_dict()
    obs = np.random.default_rng(1).normal(size=(8, 4)).astype(np.float32)
    policy.reset(8)
    policy.act(obs)
    after = agent.normalizer.state_dict()
    if mode == "ours":
        assert after["count"] == before["count"] == 0.0
    else:  # the policy shares the agent's statistics, as the authors' wrapped env does
        assert after["count"] == pytest.approx(1e-4 + 8) and after["clip"] == math.inf
        np.testing.assert_allclose(after["mean"], obs.mean(0) * 8 / (8 + 1e-4), rtol=1e-6)
        again = RunningNormalizer(4)
        again.load_state_dict(after)  # a checkpointed policy keeps updating
        assert again.update_on_act


# -- env-unit actions and torch's initialisation ---------------------------------------------

class _Actions(ReachEnv):
    """ReachEnv that keeps every action it is sent."""

    def __init__(self, n: int) -> None:
        super().__init__(n)
        self.sent: list[np.ndarray] = []

    def step(self, actions):
        self.sent.append(np.array(actions, copy=True))
        return super().step(actions)


def test_env_unit_actions_go_to_the_env_and_the_lstm_unclipped():
    n, T = 8, 40
    cfg = agent_preset("ppo-lstm", "paper").model_copy(update={
        "num_envs": n, "rollout_steps": T, "minibatch_size": 4 * T, "chunk_len": T,
        "action_units": "env", "init_std": 5.0})  # wide: many samples leave the box
    env = _Actions(n)
    agent = make_agent(cfg, env, seed=2)
    data = agent._collect()
    sent = np.array(env.sent)
    np.testing.assert_array_equal(sent, data["action"])  # the sample itself, in env units
    high = env.single_action_space.high
    assert (np.abs(sent) > high).any()
    # the LSTM's previous action is the raw sample (zero at an episode's start)
    prev = agent._prev_a_buf
    keep = ~data["start"][1:]
    np.testing.assert_array_equal(prev[1:][keep], data["action"][:-1][keep])
    # acting: the mean unclipped, reported to the evaluation in unit actions
    policy = agent.policy()
    policy.reset(n)
    out = policy.act(np.random.default_rng(0).normal(size=(n, 4)).astype(np.float32))
    np.testing.assert_array_equal(out, policy.prev_action.numpy())
    half = 0.5 * (high - env.single_action_space.low)
    np.testing.assert_allclose(policy.last_mean, (out - env.single_action_space.low) / half - 1,
                               rtol=1e-6, atol=1e-6)
    # unit actions, for contrast: clipped to the box
    unit = make_agent(cfg.model_copy(update={"action_units": "unit"}), _Actions(n), seed=2)
    unit._collect()
    assert (np.abs(np.array(unit.env.sent)) <= high).all()


def test_torch_initialisation_redraws_every_layer_within_torchs_bounds():
    cfg = agent_preset("ppo-lstm", "authors-code").model_copy(
        update={"num_envs": 8, "rollout_steps": 40, "minibatch_size": 160, "chunk_len": 40})
    net = make_agent(cfg, ReachEnv(8), seed=0).net
    ours = make_agent(cfg.model_copy(update={"init": "orthogonal"}), ReachEnv(8), seed=0).net
    layers = {"trunk.fc1": net.trunk.fc1, "trunk.fc2": net.trunk.fc2, "heads.mean": net.heads.mean,
              "heads.std": net.heads.std, "heads.value": net.heads.value}
    for name, layer in layers.items():
        bound = 1 / math.sqrt(layer.in_features)
        assert layer.weight.abs().max() <= bound and layer.bias.abs().max() <= bound, name
        assert layer.weight.abs().max() > 0.5 * bound and (layer.bias != 0).all(), name
    for p in net.cell.parameters():
        assert p.abs().max() <= 1 / math.sqrt(cfg.lstm_hidden)
    assert not torch.equal(net.trunk.fc1.weight, ours.trunk.fc1.weight)
    assert (ours.trunk.fc1.bias == 0).all()
    # the initial std is torch's softplus(bias) near 0.69 (0.58-0.83 + the weights' part), not
    # our init_std; the same seed draws the same network
    assert torch.nn.functional.softplus(net.heads.std.bias).sub(0.7).abs().max() < 0.15
    again = make_agent(cfg, ReachEnv(8), seed=0).net
    for a, b in zip(net.parameters(), again.parameters(), strict=True):
        assert torch.equal(a, b)


# -- a whole run ---------------------------------------------------------------------------

def test_an_authors_code_run_resumes_bit_exactly(tmp_path):
    from tests.test_runs import assert_same_state
    from uavflow.runs import prepare, resume_run, start_run
    from uavflow.runs.checkpoint import load_checkpoint

    flow = flow_file(tmp_path)

    def spec(steps):
        return {"algo": "ppo-lstm", "preset": "authors-code", "seed": 3, "env": {"max_steps": 15},
                "agent": {"num_envs": 4, "rollout_steps": 20, "chunk_len": 10,
                          "minibatch_size": 40, "epochs": 3},
                "training": {"total_steps": steps, "eval_every": 2, "eval_episodes": 4,
                             "eval_envs": 4, "checkpoint_every": 2}}

    full = start_run(prepare(spec(320), flow=flow), tmp_path / "full").run()
    half = start_run(prepare(spec(160), flow=flow), tmp_path / "half").run()
    resumed = resume_run(half.run_dir, total_steps=320).run()
    assert resumed.env_steps == full.env_steps == 320
    assert (half.run_dir / "metrics.csv").read_text() == (full.run_dir / "metrics.csv").read_text()
    a = load_checkpoint(full.run_dir / "checkpoints" / "last.pt")["agent"]
    b = load_checkpoint(half.run_dir / "checkpoints" / "last.pt")["agent"]
    assert_same_state(a, b)
    assert a["normalizer"]["update_on_act"] and a["optimizer"]["param_groups"][0]["eps"] == 1e-8


# -- issue 13's mechanisms --------------------------------------------------------------------

def test_the_value_head_learns_at_its_own_rate():
    env = ReachEnv(8)
    cfg = agent_preset("ppo", "authors-text").model_copy(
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
    spec = {"algo": "ppo", "preset": "authors-text", "flow": str(path),
            "agent": {"num_envs": 8, "rollout_steps": 40, "minibatch_size": 320}}
    with pytest.raises(ConfigError, match="complete_episodes needs agent.rollout_steps >= "
                                          "env.max_steps"):
        prepare(spec)
    spec["env"] = {"max_steps": 40}
    assert prepare(spec).config.agent.complete_episodes


def test_an_unknown_preset_names_them_all():
    from uavflow.runs import prepare

    with pytest.raises(ConfigError, match="paper, default, authors-text, authors-code, paper-best"):
        prepare({"algo": "ppo", "preset": "fast"})


def test_an_authors_update_runs_and_is_deterministic():
    cfg = agent_preset("ppo-lstm", "authors-code").model_copy(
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


# -- the differences table and the E2 spec ---------------------------------------------------

def _table_module():
    return load_benchmark("authors_code")


def test_the_differences_table_covers_the_preset_and_is_the_docs():
    table = _table_module()
    knobs = {k for row in table.ROWS for k in row.knobs}
    assert knobs == set(AUTHORS_CODE["ppo-lstm"])  # every value of the preset has its row
    assert table.updated((ROOT / "docs" / "training.md").read_text()) == (
        ROOT / "docs" / "training.md").read_text()  # python benchmarks/authors_code.py


def test_the_e2_spec_is_the_authors_code_preset_on_head_vel(tmp_path):
    """E2 is authors-code on head_vel, its batch stretched to head_vel's 81-step episodes, in
    two parts that together are the plan's 3 seeds."""
    from uavflow.envs import EnvConfig
    from uavflow.sweeps.spec import load_spec, plan_sweep

    configs = {}
    for part in "ab":
        spec = load_spec(ROOT / f"examples/sweeps/head_vel_authors_ppo_lstm_{part}.yaml")
        configs.update({(spec.name, trial): config for trial, config in
                        plan_sweep(spec, tmp_path / "sweeps").configs.items()})
    assert sorted(c.seed for c in configs.values()) == [0, 1, 2]
    for config in configs.values():
        # the record's speed is frozen into the config at planning time
        assert config.env == EnvConfig.preset("head_vel", flow_speed=config.env.flow_speed)
        assert config.env.max_steps == 81
        stretched = {"rollout_steps": 81, "chunk_len": 81, "minibatch_size": 128 * 81}
        assert config.agent == agent_preset("ppo-lstm", "authors-code").model_copy(
            update=stretched)
        assert config.agent.rollout_steps >= config.env.max_steps  # complete episodes
        assert config.training.total_steps == 10_000_000
        # tested as E1 is (head_vel_plan.md, E2): the held-out record from drawn start frames
        assert config.eval_env == config.env.model_copy(update={"start_frames": None})


@pytest.mark.parametrize("name, algo, steps", [
    ("head_vel_tuned_ppo_lstm_a", "ppo-lstm", 30_000_000),
    ("head_vel_tuned_ppo_lstm_b", "ppo-lstm", 30_000_000),
    ("head_vel_tuned_ppo", "ppo", 30_000_000),
    ("head_vel_tuned_td3_a", "td3", 2_000_000),
    ("head_vel_tuned_td3_b", "td3", 2_000_000)])
def test_the_e1_specs_are_the_default_agents_on_head_vel(tmp_path, name, algo, steps):
    """E1 (head_vel_plan.md): the `default` agents on head_vel at experiment B's budgets,
    tested on the held-out record from drawn start frames, as E2 is."""
    from uavflow.envs import EnvConfig
    from uavflow.sweeps.spec import load_spec, plan_sweep

    plan = plan_sweep(load_spec(ROOT / f"examples/sweeps/{name}.yaml"), tmp_path / "sweeps")
    for config in plan.configs.values():
        assert config.env == EnvConfig.preset("head_vel", flow_speed=config.env.flow_speed)
        assert config.eval_env == config.env.model_copy(update={"start_frames": None})
        assert config.agent == agent_preset(algo, "default")
        assert config.training.total_steps == steps
