"""Dynamics of the urban env: the kernel's flow sampling, RK4 against closed forms, speed cap."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavflow.envs.dynamics import advance, flow_arrays, sample_many, wrap_angle
from uavflow.envs.kernel import F_VX, F_VY, F_X, F_Y
from uavflow.envs.testing import paper_geometry_flow
from uavflow.envs.urban import UrbanFlowEnv
from uavflow.flow.dataset import FlowField, make_flow_dataset
from uavflow.flow.sampler import FlowSampler


def _random_record(periodic: bool, nt: int, seed: int = 0) -> FlowField:
    rng = np.random.default_rng(seed)
    x = np.linspace(-1.0, 2.0, 13, endpoint=not periodic)
    y = np.linspace(0.0, 1.5, 7, endpoint=not periodic)
    t = 0.3 + 0.1 * np.arange(nt)
    u, v = rng.normal(size=(2, nt, y.size, x.size))
    ds = make_flow_dataset(x, y, t, u, v, title="random", source="test", periodic_x=periodic,
                           periodic_y=periodic, provenance_json="{}")
    return FlowField.from_dataset(ds)


@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("nt", [1, 5])
@pytest.mark.parametrize("time_mode", ["clamp", "wrap"])
def test_kernel_flow_sampling_equals_flow_sampler(periodic: bool, nt: int, time_mode: str):
    flow = _random_record(periodic, nt)
    rng = np.random.default_rng(1)
    n = 4000
    # Inside, outside, on grid lines and at frame times.
    x = np.concatenate([rng.uniform(-2.0, 3.0, n), flow.x[rng.integers(0, flow.x.size, 50)]])
    y = np.concatenate([rng.uniform(-1.0, 2.5, n), flow.y[rng.integers(0, flow.y.size, 50)]])
    t = np.concatenate([rng.uniform(-0.5, 1.5, n), flow.time[rng.integers(0, nt, 50)]])
    ref_u, ref_v = FlowSampler(flow, time_mode).velocity(x, y, t)
    uv, grid = flow_arrays(flow, time_mode)
    u, v = sample_many(uv, grid, x, y, t)
    np.testing.assert_array_equal(u, ref_u)
    np.testing.assert_array_equal(v, ref_v)


def _advance(state, a, wd, t, dt, substeps, flow, cap=1e9, time_mode="clamp"):
    uv, grid = flow_arrays(flow, time_mode)
    return np.array(advance(*state, a, wd, t, dt, substeps, cap, uv, grid))


STILL = paper_geometry_flow("still", buildings=False, frames=3)


def test_still_flow_constant_thrust_is_exact():
    # theta constant, v = a t e, x = x0 + a t^2 / 2 e: a polynomial RK4 integrates exactly.
    th, a, T = 0.7, 1.3, 0.5
    s = _advance((0.0, 1.0, th, 0.0, 0.0, 0.0), a, 0.0, 0.0, T, 1, STILL)
    e = np.array([math.cos(th), math.sin(th)])
    np.testing.assert_allclose(s[:2], [0.0, 1.0] + 0.5 * a * T**2 * e, atol=1e-14)
    np.testing.assert_allclose(s[3:5], a * T * e, atol=1e-14)
    assert s[2] == th and s[5] == 0.0


def test_still_flow_constant_angular_acceleration_is_exact():
    th0, om0, wd, v, T = 0.2, 0.4, -0.6, (0.3, -0.1), 0.9
    s = _advance((0.5, 1.0, th0, *v, om0), 0.0, wd, 0.0, T, 1, STILL)
    np.testing.assert_allclose(s[2], th0 + om0 * T + 0.5 * wd * T**2, atol=1e-14)
    np.testing.assert_allclose(s[5], om0 + wd * T, atol=1e-14)
    np.testing.assert_allclose(s[:2], [0.5 + v[0] * T, 1.0 + v[1] * T], atol=1e-14)


def test_still_flow_turning_thrust_matches_closed_form():
    # omega constant, a constant: v turns, x follows the closed-form integral.
    th0, om, a, T = 0.3, 0.8, 1.5, 0.875
    s = _advance((0.0, 1.0, th0, 0.1, 0.2, om), a, 0.0, 0.0, T, 64, STILL)
    th = th0 + om * T
    vx = 0.1 + a / om * (math.sin(th) - math.sin(th0))
    vy = 0.2 - a / om * (math.cos(th) - math.cos(th0))
    x = 0.1 * T + a / om * (-(math.cos(th) - math.cos(th0)) / om - T * math.sin(th0))
    y = 1.0 + 0.2 * T - a / om * ((math.sin(th) - math.sin(th0)) / om - T * math.cos(th0))
    np.testing.assert_allclose(s, [x, y, th, vx, vy, om], atol=1e-10)


def test_uniform_flow_is_pure_drift_in_the_env():
    flow = paper_geometry_flow("uniform", u0=0.6, v0=-0.2, buildings=False, frames=4)
    env = UrbanFlowEnv(flow, {"start_area": {"x": (-1.5, -1.5), "y": (1.5, 1.5)},
                              "target_area": {"x": (3.0, 3.0), "y": (1.5, 1.5)}})
    env.reset(seed=3)
    for k in range(1, 11):
        env.step(np.zeros(2, np.float32))
        fs = env.core.fs[0]
        t = k * env.core.dt
        np.testing.assert_allclose([fs[F_X], fs[F_Y]], [-1.5 + 0.6 * t, 1.5 - 0.2 * t],
                                   atol=1e-12)
        assert fs[F_VX] == 0.0 and fs[F_VY] == 0.0


def _rotating_flow() -> FlowField:
    # u = -w y (1 + e t), v = w x (1 + e t): linear in x, y and t, so the sampler's
    # interpolant is this smooth field exactly and RK4 must converge at 4th order.
    x = np.linspace(-5, 5, 11)
    y = np.linspace(-5, 5, 11)
    t = np.linspace(0.0, 2.0, 3)
    T, Y, X = np.meshgrid(t, y, x, indexing="ij")
    u, v = -0.8 * Y * (1 + 0.3 * T), 0.8 * X * (1 + 0.3 * T)
    ds = make_flow_dataset(x, y, t, u, v, title="rotation", source="test", provenance_json="{}")
    return FlowField.from_dataset(ds)


def test_rk4_error_falls_as_h4_on_a_smooth_flow():
    flow = _rotating_flow()
    s0, a, wd, T = (1.0, 0.5, 0.3, 0.2, -0.1, 0.4), 1.2, 0.5, 1.0
    ref = _advance(s0, a, wd, 0.1, T, 2048, flow)
    errs = [np.abs(_advance(s0, a, wd, 0.1, T, n, flow) - ref).max() for n in (2, 4, 8, 16)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all((orders > 3.6) & (orders < 4.4)), (errs, orders)


def test_speed_cap_holds_and_is_reached():
    flow = paper_geometry_flow("waves", buildings=False)
    env = UrbanFlowEnv(flow, {"target_area": {"x": (3.8, 3.8), "y": (2.8, 2.8)},
                              "max_steps": 200, "reward": {"free_distance": 1.0},
                              "sensors": {"range": 1.0}})
    cap = env.core.speed_cap
    assert cap == pytest.approx(1.4 * flow.v_ref)
    env.reset(seed=0, options={"heading": 0.0, "start": (-1.9, 1.5)})
    speeds = []
    for _ in range(40):
        _, _, term, trunc, _ = env.step(np.array([3.0, 0.0], np.float32))
        fs = env.core.fs[0]
        speeds.append(math.hypot(fs[F_VX], fs[F_VY]))
        if term or trunc:
            break
    assert max(speeds) <= cap * (1 + 1e-12)
    assert max(speeds) == pytest.approx(cap, rel=1e-12)


def test_wrap_angle_range():
    for a in np.concatenate([np.linspace(-20, 20, 2001), [math.pi, -math.pi, 3 * math.pi]]):
        w = wrap_angle(a)
        assert -math.pi <= w < math.pi
        # The same angle, sign included (cos alone would pass a mirrored -w): a - w is a
        # whole number of turns.
        turns = (a - w) / (2 * math.pi)
        assert abs(turns - round(turns)) < 1e-12, (a, w)
        assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
