"""The trajectory-optimisation upper bound: the differentiable step is the env's step, a
closed-form minimum-time flight in still air, and replays through the real env."""

from __future__ import annotations

import numpy as np
import torch

from uavflow.envs import kernel as K
from uavflow.envs.config import EnvConfig
from uavflow.envs.core import EnvCore
from uavflow.envs.testing import paper_geometry_flow
from uavflow.evaluate import evaluate_baseline
from uavflow.reference.trajopt import Episodes, Solver, TorchDynamics, replay, upper_bounds


def _episodes(core: EnvCore) -> Episodes:
    n = core.n
    core.reset(np.ones(n, bool), list(range(n)))
    f = core.start_facts()
    return Episodes(f["start"], f["target"], core.fs[:, K.F_TH].copy(), f["start_frame"])


def test_torch_step_is_the_env_step():
    # A time-varying record that wraps in time, two RK4 substeps, random controls.
    flow = paper_geometry_flow("waves", u0=1.5, amplitude=0.8)
    cfg = EnvConfig.preset("default", substeps=2, max_steps=60)
    n = 8
    core = EnvCore(n, flow, cfg)
    ep = _episodes(core)
    rng = np.random.default_rng(1)
    u = np.stack([rng.uniform(-3, 3, (n, 60)), rng.uniform(-np.pi / 4, np.pi / 4, (n, 60))], -1)
    pos = TorchDynamics(flow, cfg).rollout(ep, torch.from_numpy(u)).numpy()
    ep2 = _episodes(core)
    assert np.array_equal(ep2.start, ep.start)
    env_pos = [core.fs[:, [K.F_X, K.F_Y]].copy()]
    alive = np.ones(n, bool)
    last = np.full(n, 60)
    for k in range(60):
        core.step(u[:, k])
        last[alive & core.ended] = k + 1
        alive &= ~core.ended
        env_pos.append(core.fs[:, [K.F_X, K.F_Y]].copy())
    env_pos = np.stack(env_pos, 1)
    for i in range(n):  # until each episode ends (then the env resets)
        np.testing.assert_allclose(pos[i, :last[i] + 1], env_pos[i, :last[i] + 1], rtol=0,
                                   atol=1e-9)
    assert last.max() > 10


def bang_bang_entry_time(D: float, r: float, A: float, V: float, dt: float) -> float:
    """Minimum entry time into the disc of radius r at distance D along the initial heading,
    from rest, for the env's step: constant thrust over a step (RK4 is exact for it), the
    speed capped to V at the step's end. Full thrust every step is optimal (each step's
    displacement v dt + a dt^2 / 2 grows with every earlier thrust), so x_k follows
    v_{k+1} = min(v_k + A dt, V), x_{k+1} = x_k + v_k dt + A dt^2 / 2, and the entry time is
    interpolated along the segment that crosses D - r, as T_upper is."""
    x = v = 0.0
    k = 0
    while True:
        x1 = x + v * dt + 0.5 * A * dt * dt
        if x1 >= D - r:
            return (k + (D - r - x) / (x1 - x)) * dt
        x, v, k = x1, min(v + A * dt, V), k + 1


def test_still_air_matches_the_bang_bang_closed_form():
    flow = paper_geometry_flow("still", buildings=False, frames=2)
    A, V, D, r, dt = 3.0, 1.0, 1.5, 0.2, 0.1
    cfg = EnvConfig.preset("default", dt=dt, max_steps=20, speed_cap=V, accel_max=A,
                           target_radius=r, heading_range=(0.0, 0.0),
                           start_area={"x": (-1.5, -1.5), "y": (1.5, 1.5)},
                           target_area={"x": (0.0, 0.0), "y": (1.5, 1.5)})
    ep = _episodes(EnvCore(1, flow, cfg))
    exact = bang_bang_entry_time(D, r, A, V, dt)
    # The continuous-time answer V/A + (D - r - V^2/2A)/V is 1.467; the env's cap at the
    # step's end lets each step overshoot the cap by A dt / 2 on average.
    assert 1.3 < exact < V / A + (D - r - V * V / (2 * A)) / V
    out = upper_bounds(flow, cfg, ep, [np.zeros((1, 20, 2))], Solver(iterations=60))
    assert out["guess"][0] == 0
    assert abs(out["t_upper"][0] - exact) / exact < 0.01, (out["t_upper"], exact)
    k = int(out["steps_upper"][0])
    assert np.mean(out["controls"][0, :k, 0]) > 0.95 * A
    assert np.max(np.abs(out["controls"][0, :k, 1])) < 0.05


def test_optimised_controls_replay_to_success_through_the_env():
    flow = paper_geometry_flow("waves", u0=1.0, amplitude=0.4)
    cfg = EnvConfig.preset("default")
    n = 6
    ep = _episodes(EnvCore(n, flow, cfg))
    # The planner baseline's own flights (the same episodes: streams 0..n-1) as guesses.
    base = evaluate_baseline("planner", flow, cfg, episodes=n, seed=0, num_envs=n)
    assert np.allclose(Episodes.from_table(base.table).start, ep.start)
    out = upper_bounds(flow, cfg, ep, [base.trajectories["action"]], Solver(iterations=25))
    ok = np.isfinite(out["t_upper"])
    won = base.table["outcome"] == "success"
    assert won.any() and np.all(ok[won])
    # Where the planner succeeded the optimum is no slower.
    assert np.all(out["steps_upper"][won] <= base.table["steps"][won])
    assert np.mean(out["steps_upper"][won]) < np.mean(base.table["steps"][won])

    rep = replay(flow, cfg, ep.take(np.flatnonzero(ok)), out["controls"][ok])
    assert np.all(rep["outcome"] == K.SUCCESS)
    assert np.array_equal(rep["steps"], out["steps_upper"][ok])
    # The same controls through the vector env's own reset draws (no overrides) agree.
    core = EnvCore(n, flow, cfg)
    core.reset(np.ones(n, bool), list(range(n)))
    done = np.zeros(n, np.int64)
    for k in range(cfg.max_steps):
        core.step(out["controls"][:, k])
        done[(done == 0) & core.ended] = core.ist[(done == 0) & core.ended, K.I_OUTCOME]
    assert np.all(done[ok] == K.SUCCESS)
