"""The fast TD3 (flat buffers, batched twin critics, written-out backward) against plain torch:
two nn.Sequential critics and an actor under autograd with ``torch.optim.Adam`` (the
implementation before issue 14). Stated tolerance, float32: Q values and gradients of one
forward/backward agree to rtol 1e-6 / atol 1e-7; the gradients inside whole updates (whose
inputs went through the batched target networks) to rtol 1e-5 / atol 1e-6; Adam is bit-exact."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from torch import nn

from tests.fixture_envs import ReachEnv
from uavflow.agents import TD3Config, make_agent
from uavflow.agents.td3 import mlp, mlp_backward, mlp_forward

CONFIG = TD3Config(num_envs=4, iteration_steps=80, learning_starts=40, batch_size=64,
                   hidden=(32, 16))
ROOT = Path(__file__).resolve().parents[1]


def _agent(config: TD3Config = CONFIG):
    agent = make_agent(config, ReachEnv(config.num_envs, seed=0), seed=1)
    agent.train_iteration()  # a filled replay and trained (non-initial) weights
    return agent


def _reference_nets(agent, target: bool = False):
    """Actor and two critics as nn.Sequential with the agent's (or its targets') weights."""
    sizes = [agent.obs_dim, *agent.config.hidden]
    actor = mlp([*sizes, agent.act_dim], nn.Tanh())
    q = [mlp([agent.obs_dim + agent.act_dim, *agent.config.hidden, 1]) for _ in range(2)]
    a_layers = agent.actor_target if target else agent.actor_layers
    c_layers = agent.critic_target if target else agent.critic_layers
    with torch.no_grad():
        lins = [m for m in actor if isinstance(m, nn.Linear)]
        for lin, (w, b, *_) in zip(lins, a_layers, strict=True):
            lin.weight.copy_(w[0])
            lin.bias.copy_(b[0])
        for c, net in enumerate(q):
            lins = [m for m in net if isinstance(m, nn.Linear)]
            for lin, (w, b, *_) in zip(lins, c_layers, strict=True):
                lin.weight.copy_(w[c])
                lin.bias.copy_(b[c])
    return actor, q


def _stacked(nets: list[nn.Sequential], attr: str = "") -> list[torch.Tensor]:
    """Per layer: weight and bias (or their .grad) of the nets stacked on a leading axis."""
    lins = [[m for m in net if isinstance(m, nn.Linear)] for net in nets]
    out = []
    for layer in zip(*lins, strict=True):
        for name in ("weight", "bias"):
            ts = [getattr(lin, name) for lin in layer]
            out.append(torch.stack([t.grad if attr == "grad" else t.detach() for t in ts]))
    return out


def test_batched_critic_matches_two_sequential_critics():
    agent = _agent()
    _, q = _reference_nets(agent)
    rows = agent.replay.sample(torch.Generator().manual_seed(0), 64)
    x = torch.cat([rows[:, :agent.obs_dim], rows[:, 2 * agent.obs_dim:-2]], 1)
    y = torch.randn(64, 1)
    ref_q = [net(x) for net in q]
    loss = sum(((qc - y) ** 2).mean() for qc in ref_q)
    loss.backward()
    with torch.no_grad():
        acts = mlp_forward(agent.critic_layers, x.expand(2, -1, -1))
        mlp_backward(agent.critic_layers, acts, (acts[-1] - y) * (2.0 / 64), agent.critic_grads)
    torch.testing.assert_close(acts[-1], torch.stack(ref_q).detach(), rtol=1e-6, atol=1e-7)
    grads = [t for layer in agent.critic_grads for t in layer[:2]]
    for got, want in zip(grads, _stacked(q, "grad"), strict=True):
        torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-7)


def test_actor_gradient_is_q1_only_with_the_critic_frozen():
    agent = _agent()
    actor, q = _reference_nets(agent)
    o = agent.replay.sample(torch.Generator().manual_seed(1), 64)[:, :agent.obs_dim]
    (-q[0](torch.cat([o, actor(o)], 1)).mean()).backward()
    with torch.no_grad():
        a_acts = mlp_forward(agent.actor_layers, o.unsqueeze(0))
        pi = a_acts[-1].tanh()
        q_acts = mlp_forward(agent.q1_layers, torch.cat([o.unsqueeze(0), pi], 2))
        g = mlp_backward(agent.q1_layers, q_acts, torch.full((1, 64, 1), -1 / 64), None,
                         agent.q1_action_w)
        mlp_backward(agent.actor_layers, a_acts, g * (1 - pi * pi), agent.actor_grads)
    grads = [t[0] for layer in agent.actor_grads for t in layer[:2]]
    for got, want in zip(grads, [t[0] for t in _stacked([actor], "grad")], strict=True):
        torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-7)


def test_whole_updates_match_the_autograd_reference():
    """Two updates (critic; then critic, actor and targets) on the same batches and noise:
    each update's gradients equal the old autograd update's from the same weights (the
    actor's from the critic after its step), the targets move by polyak only with the actor.
    (Weights after Adam are not compared: a gradient within float noise of 0 may flip the
    sign of an element's first Adam step, lr.)"""
    agent = _agent()
    cfg, d = agent.config, agent.obs_dim
    agent.updates = 0  # the second update below runs the actor step (policy_delay 2)
    gen = torch.Generator().manual_seed(5)
    batches = [agent.replay.sample(gen, cfg.batch_size) for _ in range(2)]
    shift, scale = agent._norm_constants()
    for i, rows in enumerate(batches):
        actor, q = _reference_nets(agent)
        actor_t, q_t = _reference_nets(agent, target=True)
        pre_actor, pre_target = agent.actor_params.clone(), agent.target.clone()
        gen_ref = torch.Generator()
        gen_ref.set_state(agent.gen.get_state())
        agent.replay.sample = lambda _gen, _n, rows=rows: rows
        agent._update(shift, scale, [], [], [])
        # the reference: the old update, written with autograd
        both = ((rows[:, :2 * d].double() - shift) / scale).clamp(-10, 10).float()
        o, o2 = both[:, :d], both[:, d:]
        a, r, term = rows[:, 2 * d:-2], rows[:, -2], rows[:, -1]
        with torch.no_grad():
            noise = torch.randn(a.shape, generator=gen_ref) * cfg.target_noise
            a2 = (actor_t(o2) + noise.clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
                  ).clamp(-1, 1)
            x2 = torch.cat([o2, a2], 1)
            y = r + cfg.gamma * (1 - term) * torch.min(q_t[0](x2)[:, 0], q_t[1](x2)[:, 0])
        x = torch.cat([o, a], 1)
        sum(((net(x)[:, 0] - y) ** 2).mean() for net in q).backward()
        got = [t for layer in agent.critic_grads for t in layer[:2]]
        for g, want in zip(got, _stacked(q, "grad"), strict=True):
            torch.testing.assert_close(g, want, rtol=1e-5, atol=1e-6)
        if i == 0:
            assert torch.equal(agent.actor_params, pre_actor)
            assert torch.equal(agent.target, pre_target)
            continue
        _, q_after = _reference_nets(agent)  # the critic after this update's step
        (-q_after[0](torch.cat([o, actor(o)], 1)).mean()).backward()
        got = [t[0] for layer in agent.actor_grads for t in layer[:2]]
        for g, want in zip(got, [t[0] for t in _stacked([actor], "grad")], strict=True):
            torch.testing.assert_close(g, want, rtol=1e-5, atol=1e-6)
        assert torch.equal(agent.target, pre_target.lerp(agent.params, cfg.tau))


def test_adam_is_torch_fused_adam_bit_for_bit():
    agent = _agent()
    flat = agent.actor_opt
    before = flat.param.clone()
    ref = nn.Parameter(before.clone())
    opt = torch.optim.Adam([ref], lr=flat.lr, fused=True)
    for opt_state in (flat,):
        opt_state.exp_avg.zero_(), opt_state.exp_avg_sq.zero_(), opt_state.step_count.zero_()
    for k in range(3):
        g = torch.randn(before.shape, generator=torch.Generator().manual_seed(k))
        flat.grad.copy_(g)
        ref.grad = g.clone()
        flat.step()
        opt.step()
    assert torch.equal(flat.param, ref.detach())


def test_old_layout_checkpoints_convert_on_load():
    """A checkpoint of the old layout (``q1.*``/``q2.*`` critics, torch.optim.Adam states),
    committed with the paper table, loads into the flat agent with every tensor in place."""
    path = next((ROOT / "benchmarks/results/paper_table_runs/td3").glob("*/checkpoints/"
                                                                       "selected.pt"), None)
    if path is None:
        pytest.skip("no committed TD3 checkpoint")
    old = torch.load(path, weights_only=True)["agent"]
    config = TD3Config.preset("paper").model_copy(update={"num_envs": 4,
                                                          "iteration_steps": 40})
    env = ReachEnv(4, seed=0)
    env.single_observation_space = type(env.single_observation_space)(
        -1.0, 1.0, (old["spaces"]["obs_dim"],))
    agent = make_agent(config, env, seed=0)
    agent.load_state_dict(old)
    new = agent.state_dict(replay=False)
    for name in ("critic", "critic_target"):
        for key, t in new[name].items():
            assert torch.equal(t[0], old[name][f"q1.{key}"]), (name, key)
            assert torch.equal(t[1], old[name][f"q2.{key}"]), (name, key)
    for key, t in new["actor_target"].items():
        assert torch.equal(t, old["actor_target"][key])
    for key, t in agent.actor.state_dict().items():
        assert torch.equal(t, old["actor"][key])
    # Adam moments: the old per-parameter states, in the flat order
    n_actor = agent.actor_params.numel()
    old_c = old["critic_opt"]["state"]
    w0 = agent.critic_layers[0][0]
    m = agent.critic_opt.exp_avg[: w0.numel()].view_as(w0)
    n_q = len(old_c) // 2
    assert torch.equal(m[0], old_c[0]["exp_avg"]) and torch.equal(m[1], old_c[n_q]["exp_avg"])
    assert torch.equal(agent.actor_opt.exp_avg[:n_actor],
                       torch.cat([s["exp_avg"].reshape(-1) for s in
                                  old["actor_opt"]["state"].values()]))
    assert agent.critic_opt.step_count.item() == old_c[0]["step"].item()
    # and the new layout round-trips
    again = make_agent(config, env, seed=1)
    again.load_state_dict(new)
    assert torch.equal(again.params, agent.params) and torch.equal(again.target, agent.target)


def test_same_seed_same_weights_and_metrics():
    config = CONFIG.model_copy(update={"updates_per_step": 0.5})
    runs = []
    for seed in (1, 1, 2):
        agent = make_agent(config, ReachEnv(config.num_envs, seed=0), seed=seed)
        metrics = [agent.train_iteration() for _ in range(2)]
        runs.append((agent.params.clone(), agent.target.clone(), metrics))
    assert torch.equal(runs[0][0], runs[1][0]) and torch.equal(runs[0][1], runs[1][1])
    assert repr(runs[0][2]) == repr(runs[1][2])  # repr: nan == nan
    assert runs[0][2][1]["updates"] - runs[0][2][0]["updates"] == 80 * 0.5  # the UTD ratio
    assert not torch.equal(runs[0][0], runs[2][0])
