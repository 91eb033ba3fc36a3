"""Building blocks of the agents: normaliser, GAE, replay, collector, LSTM kernel, configs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from tests.fixture_envs import TIMEOUT, ReachEnv
from uavflow.agents import (
    DEFAULT_DIFFERENCES,
    PPOConfig,
    PPOLSTMConfig,
    TD3Config,
    agent_preset,
    make_agent,
    policy_from_state,
)
from uavflow.agents.base import ActionScaler, gaussian_logp, sample_gaussian
from uavflow.agents.buffers import ReplayBuffer, compute_gae
from uavflow.agents.lstm_kernel import masked_lstm
from uavflow.agents.normalizer import RunningNormalizer
from uavflow.agents.rollout import OUTCOME_NAMES, Collector


def test_normalizer_matches_batch_statistics():
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, size=(1000, 5))
    norm = RunningNormalizer(5)
    for chunk in np.array_split(data, 7):
        norm.update(chunk)
    np.testing.assert_allclose(norm.mean, data.mean(0), rtol=1e-12)
    np.testing.assert_allclose(norm.var, data.var(0), rtol=1e-10)
    z = norm(data)
    assert z.dtype == np.float32
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-5)
    other = RunningNormalizer(5)
    other.load_state_dict(norm.state_dict())
    np.testing.assert_array_equal(other(data), z)
    assert np.array_equal(RunningNormalizer(5, enabled=False)(data), data.astype(np.float32))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_normalizer_kernels_give_numpys_bits(dtype):
    """The compiled moments and normalisation equal numpy's float64 formulas bit for bit
    (float32 observations from the env, float64 ones from users), any leading shape."""
    rng = np.random.default_rng(1)
    first, batch = (rng.normal(3.0, 5.0, size=(64, 17)).astype(dtype) for _ in range(2))
    norm = RunningNormalizer(17)
    norm.update(first)
    b = batch.astype(np.float64)
    n, total = 64, 128
    delta = b.mean(0) - norm.mean
    mean = norm.mean + delta * (n / total)
    var = (norm.var * 64 + b.var(0) * n + delta**2 * (64 * n / total)) / total
    norm.update(batch)
    assert np.array_equal(norm.mean, mean) and np.array_equal(norm.var, var)
    want = np.clip((b - mean) / np.sqrt(var + norm.eps), -10, 10).astype(np.float32)
    assert np.array_equal(norm(batch), want)
    assert np.array_equal(norm(batch.reshape(8, 8, 17)), want.reshape(8, 8, 17))
    assert np.array_equal(norm(batch[3]), want[3])


def test_sample_gaussian_matches_torch():
    """The compiled sampling: torch's action bits, the env action's bits, and the log density
    to float32 rounding."""
    import gymnasium as gym

    g = torch.Generator().manual_seed(0)
    mean, noise = torch.randn(64, 2, generator=g), torch.randn(64, 2, generator=g) * 3
    std = torch.rand(64, 2, generator=g) + 0.01
    scaler = ActionScaler(gym.spaces.Box(np.array([-2.0, 0.0], np.float32),
                                         np.array([1.0, 5.0], np.float32)))
    action, logp, env_action = sample_gaussian(mean, std, noise, scaler)
    want = mean + std * noise
    assert torch.equal(action, want)
    assert np.array_equal(env_action, scaler(want.numpy()))
    assert np.abs(env_action[:, 0]).max() <= 2.0  # clipped to the bounds
    np.testing.assert_allclose(logp, gaussian_logp(want, mean, std).numpy(), rtol=1e-6,
                               atol=1e-6)
    u = np.linspace(-1.5, 1.5, 12).reshape(3, 2, 2)
    ref = (scaler.low + 0.5 * (np.clip(u, -1, 1) + 1) * (scaler.high - scaler.low))
    assert np.array_equal(scaler(u), ref.astype(np.float32))


def _gae_reference(r, v, last, term, trunc, valid, gamma, lam):
    """Per-env, per-episode GAE written the slow obvious way."""
    T, N = r.shape
    adv = np.zeros((T, N))
    for n in range(N):
        vals = np.append(v[:, n], last[n])
        running = 0.0
        for t in reversed(range(T)):
            if not valid[t, n]:
                running = 0.0
                continue
            boot = 0.0 if term[t, n] else vals[t + 1]
            delta = r[t, n] + gamma * boot - v[t, n]
            cont = t + 1 < T and not (term[t, n] or trunc[t, n])
            running = delta + (gamma * lam * running if cont else 0.0)
            adv[t, n] = running
    return adv


def test_gae_bootstraps_truncation_and_cuts_at_autoreset():
    rng = np.random.default_rng(1)
    T, N = 12, 3
    r, v, last = rng.normal(size=(T, N)), rng.normal(size=(T, N)), rng.normal(size=N)
    term = np.zeros((T, N), bool)
    trunc = np.zeros((T, N), bool)
    valid = np.ones((T, N), bool)
    term[3, 0], valid[4, 0] = True, False  # terminated, then the autoreset step
    trunc[6, 1], valid[7, 1] = True, False  # timeout: bootstrap from V(final obs) = v[7]
    trunc[11, 2] = True  # timeout at the rollout's last step: bootstrap from last
    adv, ret = compute_gae(r, v, last, term, trunc, valid, 0.9, 0.8)
    ref = _gae_reference(r, v, last, term, trunc, valid, 0.9, 0.8)
    np.testing.assert_allclose(adv[valid], ref[valid], rtol=1e-12)
    np.testing.assert_allclose(ret, adv + v)
    assert adv[6, 1] == pytest.approx(r[6, 1] + 0.9 * v[7, 1] - v[6, 1])
    assert adv[3, 0] == pytest.approx(r[3, 0] - v[3, 0])


def test_replay_buffer_wraps_and_round_trips():
    buf = ReplayBuffer(5, 2, 1)
    for k in range(3):
        n = 2
        buf.add(np.full((n, 2), k), np.full((n, 1), k), np.full(n, k), np.full((n, 2), k),
                np.zeros(n))
    assert buf.size == 5 and buf.pos == 1
    assert buf.obs[0, 0] == 2  # the 6th transition overwrote slot 0
    other = ReplayBuffer(5, 2, 1)
    other.load_state_dict(buf.state_dict())
    gen1, gen2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    rows = buf.sample(gen1, 8)
    assert torch.equal(rows, other.sample(gen2, 8)) and rows.shape == (8, 2 + 2 + 1 + 2)
    assert buf.obs[:, 1].tolist() == [2.0, 0.0, 1.0, 1.0, 2.0]
    assert torch.equal(rows[:, 4], rows[:, 0])  # the action column of each sampled row
    big = ReplayBuffer(4, 1, 1)  # a batch larger than the buffer keeps its last rows
    big.add(np.arange(6.0)[:, None], np.zeros((6, 1)), np.arange(6.0), np.zeros((6, 1)),
            np.zeros(6))
    assert big.size == 4 and big.pos == 2 and big.reward.tolist() == [4.0, 5.0, 2.0, 3.0]


def test_collector_drops_autoreset_steps_and_records_outcomes():
    env = ReachEnv(2, seed=0)
    col = Collector(env)
    col.reset(seed=0)
    env.max_steps = 3
    valids = []
    for _ in range(8):
        res = col.step(np.zeros((2, 2), np.float32))  # standing still -> timeout every 3 steps
        valids.append(res.valid.copy())
        if not res.valid.all():
            assert np.all(res.reward[~res.valid] == 0)
    assert [bool(v[0]) for v in valids] == [True, True, True, False, True, True, True, False]
    eps = col.pop_episodes()
    assert len(eps) == 4 and all(e.length == 3 and e.outcome == TIMEOUT for e in eps)


def test_outcome_codes_match_the_urban_env():
    from uavflow.envs.kernel import OUTCOMES

    assert OUTCOME_NAMES == {i: name for i, name in enumerate(OUTCOMES) if i}


def _reference_lstm(xproj, h, c, keep, w):
    outs = []
    for t in range(xproj.shape[1]):
        k = keep[:, t, None]
        i, f, g, o = (xproj[:, t] + (h * k) @ w.t()).chunk(4, -1)
        c = torch.sigmoid(f) * (c * k) + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        outs.append(h)
    return torch.stack(outs, 1)


def test_lstm_kernel_matches_autograd_values_and_gradients():
    gen = torch.Generator().manual_seed(0)
    B, L, H = 4, 9, 3
    args = [torch.randn(B, L, 4 * H, generator=gen, dtype=torch.float64),
            torch.randn(B, H, generator=gen, dtype=torch.float64),
            torch.randn(B, H, generator=gen, dtype=torch.float64),
            (torch.rand(B, L, generator=gen) > 0.3).double(),
            torch.randn(4 * H, H, generator=gen, dtype=torch.float64)]
    for i in (0, 1, 2, 4):
        args[i].requires_grad_(True)
    out = masked_lstm(*args)
    ref = _reference_lstm(*args)
    torch.testing.assert_close(out, ref, rtol=1e-12, atol=1e-12)
    weights = torch.randn(out.shape, generator=gen, dtype=torch.float64)
    grads = torch.autograd.grad((out * weights).sum(), [args[i] for i in (0, 1, 2, 4)])
    grads_ref = torch.autograd.grad((ref * weights).sum(), [args[i] for i in (0, 1, 2, 4)])
    for g, g_ref in zip(grads, grads_ref, strict=True):
        torch.testing.assert_close(g, g_ref, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("skip", [False, True])
def test_lstm_network_steps_and_sequences_agree(skip):
    from uavflow.agents.ppo_lstm import ActorCriticLSTM

    torch.manual_seed(0)
    cfg = PPOLSTMConfig(num_envs=3, rollout_steps=7, chunk_len=7, minibatch_size=21, skip=skip)
    net = ActorCriticLSTM(5, 2, cfg)
    assert net.heads.mean.in_features == (48 if skip else 16)
    B, L = 3, 7
    obs, act, rew = torch.randn(B, L, 5), torch.rand(B, L, 2) * 2 - 1, torch.randn(B, L)
    start = torch.rand(B, L) < 0.2
    h0, c0 = torch.randn(B, 16), torch.randn(B, 16)
    with torch.no_grad():
        mean, std, value = net.sequence(obs, act, rew, start, h0, c0)
        h, c = h0, c0
        for t in range(L):
            m, s, v, h, c = net.step(obs[:, t], act[:, t], rew[:, t], h, c, (~start[:, t]).float())
            torch.testing.assert_close(m, mean[:, t], rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(s, std[:, t], rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(v, value[:, t], rtol=1e-5, atol=1e-6)


def test_presets_paper_values_and_stated_defaults():
    p = PPOLSTMConfig.preset("paper")
    assert (p.clip, p.gamma, p.gae_lambda, p.lr, p.epochs) == (0.2, 0.99, 0.95, 1e-4, 4)
    assert p.num_envs == 256 and p.minibatch_size == 128 * p.rollout_steps
    assert p.hidden == (64, 32) and p.lstm_hidden == 16
    t = TD3Config.preset("paper")
    assert (t.lr_actor, t.lr_critic, t.hidden) == (1e-4, 1e-3, (256, 128, 64, 32))
    for algo, diffs in DEFAULT_DIFFERENCES.items():
        paper, default = agent_preset(algo, "paper"), agent_preset(algo, "default")
        changed = {k for k in type(paper).model_fields if getattr(paper, k) != getattr(default, k)}
        assert changed == set(diffs), algo


def test_configs_reject_unknown_keys_wrong_types_and_bad_shapes():
    with pytest.raises(ValidationError, match="Extra inputs"):
        PPOConfig(learning_rate=1e-3)
    with pytest.raises(ValidationError):
        PPOConfig(lr="fast")
    with pytest.raises(ValidationError, match="must divide"):
        PPOConfig(num_envs=3, rollout_steps=10, minibatch_size=7)
    with pytest.raises(ValidationError, match="chunk_len"):
        PPOLSTMConfig(num_envs=4, rollout_steps=30, chunk_len=20, minibatch_size=60)
    cfg = PPOLSTMConfig.preset("default")
    with pytest.raises(ValidationError):
        cfg.lr = 1.0  # frozen


@pytest.mark.parametrize("config", [
    PPOConfig(num_envs=4, rollout_steps=20, minibatch_size=40),
    PPOLSTMConfig(num_envs=4, rollout_steps=20, chunk_len=10, minibatch_size=40),
    PPOLSTMConfig(num_envs=4, rollout_steps=20, chunk_len=10, minibatch_size=40, skip=True),
    PPOLSTMConfig(num_envs=4, rollout_steps=20, chunk_len=10, minibatch_size=40,
                  separate_value=True),
    TD3Config(num_envs=4, iteration_steps=80, learning_starts=40, batch_size=16),
], ids=lambda c: c.algo)
def test_policy_from_state_acts_like_the_agent(config):
    agent = make_agent(config, ReachEnv(4, seed=0), seed=0)
    agent.train_iteration()
    policy = policy_from_state(config, agent.state_dict())
    reference = agent.policy()
    env_a, env_b = ReachEnv(3, seed=5), ReachEnv(3, seed=5)
    obs_a, _ = env_a.reset(seed=5)
    obs_b, _ = env_b.reset(seed=5)
    policy.reset(3)
    reference.reset(3)
    for _ in range(30):
        act_a, act_b = policy.act(obs_a), reference.act(obs_b)
        np.testing.assert_array_equal(act_a, act_b)
        assert np.all(act_a >= env_a.single_action_space.low)
        assert np.all(act_a <= env_a.single_action_space.high)
        obs_a, r, te, tr, _ = env_a.step(act_a)
        policy.observe(r, te, tr)
        obs_b, r, te, tr, _ = env_b.step(act_b)
        reference.observe(r, te, tr)
