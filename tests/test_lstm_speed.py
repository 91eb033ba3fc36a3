"""The fused PPO+LSTM network (uavflow.agents.lstm_kernel) against a plain torch reference.

The reference is the same module's parameters run the obvious way: ``Trunk`` and
``GaussianHeads`` in torch, the recurrence as ``nn.LSTMCell`` step by step, autograd for the
gradients. In float64 the fused path uses libm's tanh/exp, so it must agree to rounding
(1e-10): that checks the hand-written backward pass. In float32 it uses the rational tanh:
measured max deviations over these tests are 2.4e-7 (mean, std, value) and 4.8e-6 in
gradients of size up to ~10, so the tolerance is 1e-5 relative plus 2e-5 absolute.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch
from torch import nn

from tests.fixture_envs import ReachEnv
from uavflow.agents import PPOLSTMConfig, make_agent
from uavflow.agents.base import gaussian_logp
from uavflow.agents.lstm_kernel import _bias_tanh
from uavflow.agents.ppo_lstm import ActorCriticLSTM

F64 = {"rtol": 1e-10, "atol": 1e-10}
F32 = {"rtol": 1e-5, "atol": 2e-5}


def reference(net: ActorCriticLSTM, obs, act, rew, start, h, c):
    """mean, std, value (B, L, .) of chunks (B, L, .) in plain torch, autograd-able."""
    feats = net.trunk(obs)
    x = torch.cat([feats, act, rew.unsqueeze(-1)], -1)
    keep = (~start).to(obs.dtype)
    outs = []
    for t in range(x.shape[1]):
        k = keep[:, t, None]
        h, c = net.cell(x[:, t], (h * k, c * k))
        outs.append(h)
    hs = torch.stack(outs, 1)
    return net.heads(torch.cat([feats, hs], -1) if net.skip else hs)


def reference_both(net: ActorCriticLSTM, obs, act, rew, start, h, c):
    """:func:`reference` of a net whose value may come from a separate critic network (the
    state's first rows are the actor's LSTM, the rest the critic's)."""
    if net.critic is None:
        return reference(net, obs, act, rew, start, h, c)
    n = net.hidden_size
    mean, std, _v = reference(net, obs, act, rew, start, h[:, :n], c[:, :n])
    return mean, std, reference(net.critic, obs, act, rew, start, h[:, n:], c[:, n:])[2]


def _net_and_chunks(dtype, skip, B=5, L=11, seed=0, separate_value=False):
    torch.manual_seed(seed)
    cfg = PPOLSTMConfig(num_envs=B, rollout_steps=L, chunk_len=L, minibatch_size=B * L, skip=skip,
                        separate_value=separate_value)
    net = ActorCriticLSTM(7, 2, cfg).to(dtype)
    with torch.no_grad():  # fresh biases and heads are near zero: make every path matter
        for part in (net, net.critic) if separate_value else (net,):
            for p in (part.cell.bias_ih, part.cell.bias_hh, *part.heads.parameters()):
                p.uniform_(-1, 1)
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(B, L, 7, generator=g, dtype=dtype)
    act = torch.rand(B, L, 2, generator=g, dtype=dtype) * 2 - 1
    rew = torch.randn(B, L, generator=g, dtype=dtype)
    start = torch.rand(B, L, generator=g) < 0.2
    start[0, 0], start[1, 0] = True, False
    h0, c0 = (torch.randn(B, net.state_size, generator=g, dtype=dtype) for _ in range(2))
    return net, (obs, act, rew, start, h0, c0)


@pytest.mark.parametrize("skip", [False, True])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_fused_sequence_matches_torch_values_and_gradients(dtype, skip):
    net, chunks = _net_and_chunks(dtype, skip)
    tol = F64 if dtype == torch.float64 else F32
    got, want = net.sequence(*chunks), reference(net, *chunks)
    for g, w in zip(got, want, strict=True):
        assert g.dtype == dtype
        torch.testing.assert_close(g, w, **tol)
    gen = torch.Generator().manual_seed(1)
    weights = [torch.randn(w.shape, generator=gen, dtype=dtype) for w in want]
    params = list(net.parameters())
    def loss(outs):
        return sum((o * w).sum() for o, w in zip(outs, weights, strict=True))

    grads = torch.autograd.grad(loss(got), params)
    grads_ref = torch.autograd.grad(loss(want), params)
    for (name, _p), g, g_ref in zip(net.named_parameters(), grads, grads_ref, strict=True):
        assert g_ref.abs().max() > 1e-2, name  # every parameter's gradient is exercised
        torch.testing.assert_close(g, g_ref, **tol, msg=name)


def test_separate_value_network_is_two_networks():
    """With ``separate_value`` the actor's outputs and the value are two networks' (the
    references on the two halves of the state), and each loss moves only its own network."""
    dtype = torch.float64
    net, chunks = _net_and_chunks(dtype, skip=False, separate_value=True)
    assert net.state_size == 32 and net.critic is not None and net.critic.critic is None
    got, want = net.sequence(*chunks), reference_both(net, *chunks)
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w, **F64)
    actor = [p for n, p in net.named_parameters() if not n.startswith("critic.")]
    critic = list(net.critic.parameters())
    assert {id(p) for p in net.value_parameters()} == {id(p) for p in critic}
    value_grads = torch.autograd.grad(got[2].square().sum(), actor + critic, allow_unused=True,
                                      retain_graph=True)
    assert all(g is None or not g.any() for g in value_grads[:len(actor)])
    ref_grads = torch.autograd.grad(want[2].square().sum(), critic, allow_unused=True)
    for g, g_ref in zip(value_grads[len(actor):], ref_grads, strict=True):
        if g_ref is None:  # the critic's own action heads feed nothing
            assert g is None or not g.any()
        else:
            torch.testing.assert_close(g, g_ref, **F64)
    policy_grads = torch.autograd.grad((got[0].sum() + got[1].sum()), critic, allow_unused=True)
    assert all(g is None or not g.any() for g in policy_grads)
    with torch.no_grad():  # and a step carries both states as the sequence does
        obs, act, rew, start, h, c = chunks
        for t in range(obs.shape[1]):
            m, s, v, h, c = net.step(obs[:, t], act[:, t], rew[:, t], h, c,
                                     (~start[:, t]).to(dtype))
            assert h.shape == (obs.shape[0], 32)
            for out, w in ((m, want[0][:, t]), (s, want[1][:, t]), (v, want[2][:, t])):
                torch.testing.assert_close(out, w, **F64)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_fused_step_carries_the_state_like_the_sequence(dtype):
    net, (obs, act, rew, start, h, c) = _net_and_chunks(dtype, skip=False)
    tol = F64 if dtype == torch.float64 else F32
    with torch.no_grad():
        mean, std, value = reference(net, obs, act, rew, start, h, c)
        for t in range(obs.shape[1]):
            m, s, v, h, c = net.step(obs[:, t], act[:, t], rew[:, t], h, c,
                                     (~start[:, t]).to(dtype))
            for got, want in ((m, mean[:, t]), (s, std[:, t]), (v, value[:, t])):
                torch.testing.assert_close(got, want, **tol)


@pytest.mark.parametrize("separate_value", [False, True], ids=["shared", "separate"])
def test_agent_rollout_and_minibatches_match_the_reference(separate_value):
    """What the agent stores while collecting (log-probabilities of its actions, values) and
    what a minibatch of its chunks evaluates to, against the reference on the same chunks."""
    cfg = PPOLSTMConfig(num_envs=4, rollout_steps=24, chunk_len=8, minibatch_size=32,
                        separate_value=separate_value, lr_value=3e-3 if separate_value else None)
    agent = make_agent(cfg, ReachEnv(4, seed=0), seed=0)
    agent.train_iteration()  # trained weights, a warm normaliser
    data = agent._collect()
    batch = agent._to_batch(data)
    stored_value = torch.from_numpy(data["value"]).reshape(3, 8, 4).transpose(1, 2).reshape(12, 8)
    chunks = torch.arange(batch["action"].shape[0])
    prev = batch["prev_fm"]  # (A + 1, L, C) -> chunk-major (C, L, .)
    act_prev, rew_prev = prev[:-1].permute(2, 1, 0), prev[-1].t()
    obs = batch["obs_fm"].permute(2, 1, 0)
    start = batch["keep_fm"][0].t() == 0
    h0, c0 = batch["h0_fm"].t(), batch["c0_fm"].t()
    with torch.no_grad():
        mean, std, value = reference_both(agent.net, obs, act_prev, rew_prev, start, h0, c0)
        logp = gaussian_logp(batch["action"], mean, std)
        valid = batch["valid"].bool()
        torch.testing.assert_close(logp[valid], batch["logp"][valid], **F32)
        torch.testing.assert_close(value[valid], stored_value[valid], **F32)
        idx = chunks[torch.randperm(len(chunks), generator=torch.Generator().manual_seed(0))[:5]]
        m, s, v, i = agent._evaluate_minibatch(batch, idx)
        for got, want in ((m, mean[i]), (s, std[i]), (v, value[i])):
            torch.testing.assert_close(got, want, **F32)


def test_rational_tanh_error_is_as_stated():
    x = np.linspace(-12, 12, 400_001, dtype=np.float32).reshape(1, -1)
    y = x.copy()
    _bias_tanh(y, np.zeros(1, np.float32))
    err = np.abs(y.astype(np.float64) - np.tanh(x.astype(np.float64))).max()
    assert 1e-8 < err < 3.5e-7  # the module docstring's 3.4e-7, and not libm's (exact-ish)
    assert np.all(np.abs(y) <= 1)
    # Not monotone to the last bit: near |x| = 1-8 it wiggles by up to 4.2e-7 (3.5 ulp at 1).
    assert np.diff(y[0]).min() > -5e-7


def _cpu_seconds(fn, reps: int = 5) -> float:
    fn()
    best = math.inf
    for _ in range(reps):
        t0 = time.thread_time()
        fn()
        best = min(best, time.thread_time() - t0)
    return best


def test_fused_minibatch_is_several_times_faster_than_autograd():
    """A `default`-preset minibatch (16 chunks of 80 steps), forward and backward, in CPU time
    (robust to a busy machine): measured 7.2x; assert 3x."""
    torch.set_num_threads(1)
    net, chunks = _net_and_chunks(torch.float32, skip=False, B=16, L=80)

    def run(f):
        return lambda: sum(o.sum() for o in f(net, *chunks)).backward()

    fused = _cpu_seconds(run(ActorCriticLSTM.sequence))
    plain = _cpu_seconds(run(reference))
    assert plain / fused > 3.0, (plain, fused)


def test_cell_is_still_an_lstmcell():
    """Checkpoints keep torch's parameter names and shapes."""
    net, _ = _net_and_chunks(torch.float32, skip=False)
    assert isinstance(net.cell, nn.LSTMCell)
    assert [n for n, _ in net.named_parameters()][4:8] == [
        "cell.weight_ih", "cell.weight_hh", "cell.bias_ih", "cell.bias_hh"]


@pytest.mark.parametrize("separate_value", [False, True], ids=["shared", "separate"])
def test_training_path_gradient_equals_autograd_through_the_fused_node(separate_value):
    """The update's path (:meth:`ActorCriticLSTM.train_forward`, no autograd engine) sets
    every parameter's gradient to the bits autograd through :class:`FusedNet` gives."""
    cfg = PPOLSTMConfig(num_envs=4, rollout_steps=24, chunk_len=8, minibatch_size=32,
                        separate_value=separate_value)
    agent = make_agent(cfg, ReachEnv(4, seed=0), seed=0)
    agent.train_iteration()
    batch = agent._to_batch(agent._collect())
    idx = torch.tensor([5, 0, 9, 2])
    g = torch.Generator().manual_seed(1)
    inputs = agent._minibatch_inputs(batch, idx)
    mean, std, value, backward = agent.net.train_forward(*inputs)
    grads = [torch.randn(x.shape, generator=g) for x in (mean, std, value)]
    backward(*grads)
    mine = {n: p.grad.clone() for n, p in agent.net.named_parameters()}
    agent.optimizer.zero_grad(set_to_none=True)
    m2, s2, v2, _h, _c = agent.net.fused(*agent._minibatch_inputs(batch, idx))
    for a, b in ((mean, m2), (std, s2), (value, v2)):
        assert torch.equal(a, b)
    torch.autograd.backward((m2, s2, v2), grads)
    for name, p in agent.net.named_parameters():
        assert torch.equal(mine[name], p.grad), name
