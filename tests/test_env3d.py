"""The 3D urban env: flow sampling, RK4 order, rays against brute-force marching, outcomes,
rewards, batched = single bit for bit, Gymnasium / SB3 compatibility."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from uavflow.envs import TERMS, EnvConfig3D
from uavflow.envs import kernel3d as K3
from uavflow.envs.dynamics3d import advance3d, flow_arrays3d, sample_many3d
from uavflow.envs.sensors3d import N_RAYS3D, range_finders3d, ray_table
from uavflow.envs.testing import PAPER_BOXES6, paper_geometry_flow3d
from uavflow.envs.urban3d import UrbanFlow3DEnv, UrbanFlow3DVectorEnv
from uavflow.envs.vector import OUTCOME_CODES
from uavflow.errors import ConfigError, UavflowError
from uavflow.flow.dataset import FlowField3D, make_flow_dataset3d

FLOW = paper_geometry_flow3d("waves")
SLOW = paper_geometry_flow3d("waves", u0=0.3, amplitude=0.3)


def _record(fn, n: int = 11, nt: int = 3, periodic_z: bool = False) -> FlowField3D:
    x = np.linspace(-5, 5, n)
    y = np.linspace(0, 5, n)
    z = np.linspace(-5, 5, n, endpoint=not periodic_z)
    t = np.linspace(0.0, 2.0, nt)
    T, Z, Y, X = np.meshgrid(t, z, y, x, indexing="ij")
    u, v, w = fn(X, Y, Z, T)
    ds = make_flow_dataset3d(x, y, z, t, u, v, w, title="test", source="test",
                             periodic_z=periodic_z, provenance_json="{}")
    return FlowField3D.from_dataset(ds)


def test_flow_sampling_is_trilinear_in_space_and_linear_in_time():
    rng = np.random.default_rng(0)
    f = _record(lambda X, Y, Z, T: rng.normal(size=(3, *X.shape)), n=7, nt=4)
    uvw, grid = flow_arrays3d(f, "clamp")
    n = 3000
    pts = np.stack([rng.uniform(f.time[0], f.time[-1], n), rng.uniform(-5, 5, n),
                    rng.uniform(0, 5, n), rng.uniform(-5, 5, n)], axis=1)  # (t, z, y, x)
    got = sample_many3d(uvw, grid, pts[:, 3], pts[:, 2], pts[:, 1], pts[:, 0])
    for c, comp in enumerate((f.u, f.v, f.w)):
        ref = RegularGridInterpolator((f.time, f.z, f.y, f.x), comp.astype(np.float64))(pts)
        np.testing.assert_allclose(got[:, c], ref, rtol=0, atol=1e-6)
    # Outside the domain the edge value is held (as in 2D); past the end, the last frame.
    edge = sample_many3d(uvw, grid, np.array([9.0]), np.array([9.0]), np.array([-9.0]),
                         np.array([5.0]))
    np.testing.assert_allclose(edge[0], [f.u[-1, 0, -1, -1], f.v[-1, 0, -1, -1],
                                         f.w[-1, 0, -1, -1]], atol=1e-7)


def test_periodic_span_wraps_the_z_axis():
    rng = np.random.default_rng(1)
    f = _record(lambda X, Y, Z, T: rng.normal(size=(3, *X.shape)), n=8, nt=1, periodic_z=True)
    uvw, grid = flow_arrays3d(f, "clamp")
    period = 10.0
    z = rng.uniform(-5, 5, 200)
    a = sample_many3d(uvw, grid, np.full(200, 0.3), np.full(200, 1.1), z, np.zeros(200))
    b = sample_many3d(uvw, grid, np.full(200, 0.3), np.full(200, 1.1), z + period,
                      np.zeros(200))
    np.testing.assert_allclose(a, b, atol=1e-12)


def _advance(s0, a, wd, ay, dt, substeps, flow, cap=1e9, vcap=1e9, t=0.1, kappa=0.0):
    uvw, grid = flow_arrays3d(flow, "clamp")
    return np.array(advance3d(tuple(float(v) for v in s0), a, wd, ay, kappa, t, dt, substeps,
                              cap, vcap, uvw, grid))


def test_rk4_is_fourth_order_on_a_smooth_flow_and_exact_for_thrust():
    # Linear in x, y, z and t: the interpolant is this field exactly.
    rot = _record(lambda X, Y, Z, T: (-0.8 * Z * (1 + 0.3 * T), 0.2 * (Y - 2) * (1 + 0.3 * T),
                                      0.8 * X * (1 + 0.3 * T)))
    s0, a, wd, ay, T = (1.0, 2.0, 0.5, 0.3, 0.2, 0.1, -0.1, 0.4), 1.2, 0.5, -0.4, 1.0
    ref = _advance(s0, a, wd, ay, T, 2048, rot)
    errs = [np.abs(_advance(s0, a, wd, ay, T, n, rot) - ref).max() for n in (2, 4, 8, 16)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all((orders > 3.6) & (orders < 4.4)), (errs, orders)
    # Still air, heading fixed: x = a t^2/2 (cos psi, sin psi) horizontally, y = a_y t^2/2.
    still = _record(lambda X, Y, Z, T: (0 * X, 0 * X, 0 * X))
    psi = 0.7
    s = _advance((0.0, 1.0, 0.0, psi, 0.0, 0.0, 0.0, 0.0), 1.3, 0.0, -0.6, 0.5, 1, still)
    np.testing.assert_allclose(s[:3], [0.5 * 1.3 * 0.25 * math.cos(psi), 1.0 - 0.5 * 0.6 * 0.25,
                                       0.5 * 1.3 * 0.25 * math.sin(psi)], atol=1e-14)


def test_speed_caps_hold_horizontally_and_vertically():
    still = _record(lambda X, Y, Z, T: (0 * X, 0 * X, 0 * X))
    s = _advance((0.0, 1.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0), 3.0, 0.0, 3.0, 2.0, 8, still,
                 cap=1.5, vcap=0.5)
    assert math.hypot(s[4], s[6]) == pytest.approx(1.5, rel=1e-12)
    assert s[5] == 0.5 and math.atan2(s[6], s[4]) == pytest.approx(0.3)


def _march(o: np.ndarray, d: np.ndarray, boxes: np.ndarray, ground: bool, rng: float,
           ds: float) -> np.ndarray:
    """Distance to the first sample point inside a box (or below the ground), marching."""
    s = np.arange(0.0, rng + ds, ds)
    p = o[:, None, :] + s[None, :, None] * d[:, None, :]  # (rays, samples, 3)
    hit = np.zeros(p.shape[:2], dtype=bool)
    for x0, x1, y0, y1, z0, z1 in boxes:
        hit |= ((p[..., 0] >= x0) & (p[..., 0] <= x1) & (p[..., 1] >= y0) & (p[..., 1] <= y1)
                & (p[..., 2] >= z0) & (p[..., 2] <= z1))
    if ground:
        hit |= p[..., 1] <= 0.0
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), -1)
    return np.where(first >= 0, s[np.maximum(first, 0)], rng)


@pytest.mark.parametrize("ground", [False, True])
def test_rays_match_brute_force_marching(ground: bool):
    rng = np.random.default_rng(3 + ground)
    n, incline, max_dist, ds = 150, 0.4, 2.0, 1e-3
    x, y, z = rng.uniform(-1.0, 2.5, n), rng.uniform(0.05, 1.3, n), rng.uniform(-1.0, 1.0, n)
    psi = rng.uniform(-math.pi, math.pi, n)
    free = ~np.array([any(b[0] <= a <= b[1] and b[2] <= c <= b[3] and b[4] <= e <= b[5]
                          for b in PAPER_BOXES6) for a, c, e in zip(x, y, z, strict=True)])
    x, y, z, psi = x[free], y[free], z[free], psi[free]
    got = range_finders3d(x, y, z, psi, PAPER_BOXES6, max_dist=max_dist, incline=incline,
                          y_ground=0.0 if ground else None)
    # Directions from the definition: azimuth psi + 2 pi k / 9 (k = -4..4) level, then
    # ahead at +-incline, then straight down.
    az = np.concatenate([2 * np.pi * np.arange(-4, 5) / 9, np.zeros(3)])
    el = np.concatenate([np.zeros(9), [incline, -incline, -np.pi / 2]])
    A = psi[:, None] + az[None]
    E = np.broadcast_to(el, A.shape)
    d = np.stack([np.cos(E) * np.cos(A), np.sin(E), np.cos(E) * np.sin(A)], -1).reshape(-1, 3)
    o = np.repeat(np.stack([x, y, z], 1), N_RAYS3D, axis=0)
    ref = _march(o, d, PAPER_BOXES6, ground, max_dist, ds).reshape(got.shape)
    # The march finds the first sample inside, at most one step past the true surface.
    err = ref - got
    assert np.all((err >= -1e-9) & (err <= ds + 1e-9)), np.abs(err).max()
    assert (got < max_dist).mean() > 0.15  # the rays do meet things
    if ground:  # where no box is below, the down ray reads the altitude
        clear = ~np.array([any(b[0] <= a <= b[1] and b[4] <= e <= b[5] for b in PAPER_BOXES6)
                           for a, e in zip(x, z, strict=True)])
        np.testing.assert_allclose(got[clear, -1], np.minimum(y[clear], max_dist), atol=1e-12)


def test_ray_table_is_exact_on_the_axes():
    t = ray_table(math.pi / 6)
    assert t.shape == (N_RAYS3D, 4)
    assert tuple(t[4]) == (1.0, 0.0, 1.0, 0.0) and tuple(t[-1]) == (1.0, 0.0, 0.0, -1.0)


def _episode(env, action, limit=500):
    infos = []
    for _ in range(limit):
        _, _, term, trunc, info = env.step(np.asarray(action, np.float32))
        infos.append((term, trunc, info))
        if term or trunc:
            return infos
    raise AssertionError("episode did not end")


STILL = paper_geometry_flow3d("uniform", u0=0.0)
FAST = paper_geometry_flow3d("uniform", u0=4.0, buildings=False)
CAPS = {"speed_cap": 1.5, "vertical_speed_cap": 1.0}


@pytest.mark.parametrize("case,start,target,heading,action,expected", [
    ("box", (-1.0, 0.5, 0.0), (3.0, 0.5, 0.0), 0.0, (3.0, 0.0, 0.0), "crash"),
    ("ground", (-1.5, 0.3, 1.0), (3.0, 0.5, 1.0), 0.0, (0.0, 0.0, -3.0), "crash"),
    ("top", (-1.5, 2.8, 1.0), (3.0, 0.5, 1.0), 0.0, (0.0, 0.0, 3.0), "out_of_bounds"),
    ("span", (-1.5, 1.5, 1.8), (3.0, 0.5, 1.0), math.pi / 2, (3.0, 0.0, 0.0), "out_of_bounds"),
    ("over", (-1.0, 1.3, 0.0), (-0.25 + 2.0, 1.3, 0.0), 0.0, (3.0, 0.0, 0.0), "success"),
    ("here", (2.5, 1.0, 0.0), (2.5, 1.05, 0.1), 0.0, (0.0, 0.0, 0.0), "success"),
    ("hover", (2.5, 1.0, 0.0), (3.5, 1.0, 0.0), 0.0, (0.0, 0.0, 0.0), "timeout"),
])
def test_each_outcome_on_constructed_flights(case, start, target, heading, action, expected):
    env = UrbanFlow3DEnv(STILL, {**CAPS, "dt": 0.1, "max_steps": 40, "target_radius": 0.2})
    env.reset(seed=0, options={"start": start, "target": target, "heading": heading})
    infos = _episode(env, action)
    term, trunc, info = infos[-1]
    assert info["outcome"] == expected, case
    assert (term, trunc) == ((False, True) if expected == "timeout" else (True, False))
    bonus = {"success": 50.0, "crash": -60.0, "out_of_bounds": -20.0, "timeout": 0.0}
    assert info["reward_terms"]["terminal"] == bonus[expected]
    assert info["episode_length"] == len(infos)
    assert info["episode_return"] == pytest.approx(
        sum(sum(i["reward_terms"].values()) for _, _, i in infos))


def test_a_step_through_the_target_ball_is_a_success():
    # Drift 0.35 h per step in a 4 U flow: the step's end lies past a 0.05 h ball it crosses.
    env = UrbanFlow3DEnv(FAST, {"target_radius": 0.05, "dt": 0.0875})
    env.reset(seed=0, options={"start": (2.0, 1.5, 1.0), "target": (2.2, 1.5, 1.0),
                               "heading": 0.0})
    obs, _, term, _, info = env.step(np.zeros(3, np.float32))
    assert term and info["outcome"] == "success" and obs[3] > 0.1


def test_volumes_are_validated_against_the_buildings_and_the_domain():
    with pytest.raises(ConfigError, match="overlaps a building"):
        UrbanFlow3DEnv(FLOW, {"start_volume": {"x": (-0.5, 0.0), "y": (0.2, 0.5),
                                               "z": (-0.2, 0.2)}})
    with pytest.raises(ConfigError, match="above the ground"):
        UrbanFlow3DEnv(FLOW, {"target_volume": {"x": (2.5, 3.0), "y": (0.0, 0.5),
                                                "z": (-0.2, 0.2)}})
    with pytest.raises(ConfigError, match="not inside"):
        UrbanFlow3DEnv(FLOW, {"target_volume": {"x": (2.5, 3.0), "y": (0.2, 0.5),
                                                "z": (1.0, 2.5)}})
    # Beside the building (clear in z) is fine.
    UrbanFlow3DEnv(FLOW, {"start_volume": {"x": (-0.5, 0.0), "y": (0.2, 0.5),
                                           "z": (0.6, 1.0)}})
    with pytest.raises(ConfigError, match="3D flow record"):
        UrbanFlow3DEnv(None)


def test_reward_terms_match_their_3d_definitions():
    env = UrbanFlow3DEnv(FLOW, "default")
    obs, _ = env.reset(seed=5, options={"start": (-1.0, 0.6, 0.1), "target": (3.0, 1.2, -0.3),
                                        "heading": 0.0})
    d_prev = obs[3]
    a, wd, ay = 1.5, -0.3, -0.7
    obs, r, *_, info = env.step(np.array([a, wd, ay], np.float32))
    t = info["reward_terms"]
    fs = env.core.fs[0]
    rays = obs[4:4 + N_RAYS3D]
    assert t["transition"] == pytest.approx(8.0 * (d_prev - obs[3]), rel=1e-5)
    assert rays[:9].min() > rays.min()  # a non-horizontal ray sees the nearest thing
    assert t["obstacle"] == pytest.approx(-3.0 * math.exp(-25.0 * rays.min()), rel=1e-5)
    lin = a + abs(ay)
    assert t["control"] == pytest.approx(0.3 / (1 + lin + 0.3) - 0.2 * lin - 0.5 * 0.3)
    speed = math.sqrt(fs[K3.F_VX] ** 2 + fs[K3.F_VY] ** 2 + fs[K3.F_VZ] ** 2)
    assert t["energy"] == pytest.approx(-0.2 * speed) and t["step"] == -0.2
    assert rays[4] < 2.0 and t["free_space"] == 0.0  # building 1 ahead
    order = [4, 3, 5, 2, 6, 1, 7, 0, 8]
    best = max(order, key=lambda k: (rays[k], -order.index(k)))
    assert t["best_direction"] == pytest.approx(0.1 * math.cos(2 * math.pi * (best - 4) / 9))
    assert r == pytest.approx(sum(t.values()))
    # Azimuth and elevation of the target, relative to the heading.
    ex, ey, ez = fs[K3.F_TX] - fs[K3.F_X], fs[K3.F_TY] - fs[K3.F_Y], fs[K3.F_TZ] - fs[K3.F_Z]
    psi = fs[K3.F_PSI]
    assert obs[1] == pytest.approx((math.atan2(ez, ex) - psi + math.pi) % (2 * math.pi)
                                   - math.pi, abs=1e-6)
    assert obs[2] == pytest.approx(math.atan2(ey, math.hypot(ex, ez)), abs=1e-6)


@pytest.mark.parametrize("preset", ["paper", "default", "body"])
def test_batched_matches_single_envs_bit_for_bit(preset):
    n, steps, seed = 24, 300, 7
    # A near, wide target so that random flights succeed now and then.
    cfg = {"target_radius": 0.4, "max_steps": 40,
           "target_volume": {"x": (-1.6, -0.8), "y": (0.3, 1.0), "z": (-0.6, 0.6)}}
    venv = UrbanFlow3DVectorEnv(n, SLOW, EnvConfig3D.preset(preset, **cfg))
    singles = [UrbanFlow3DEnv(SLOW, venv.config) for _ in range(n)]
    obs, vinfo = venv.reset(seed=seed)
    for i, env in enumerate(singles):
        o, info = env.reset(seed=seed + i)
        np.testing.assert_array_equal(obs[i], o)
        np.testing.assert_array_equal(vinfo["target"][i], info["target"])
    rng = np.random.default_rng(0)
    high = venv.single_action_space.high
    base = rng.uniform([-0.1, -0.5, -0.6], [0.6, 0.5, 0.6], (n, 3))
    pending = np.zeros(n, dtype=bool)
    seen = set()
    for _ in range(steps):
        act = ((base + 0.3 * rng.uniform(-1, 1, base.shape)) * high).astype(np.float32)
        obs, rew, term, trunc, info = venv.step(act)
        for i, env in enumerate(singles):
            if pending[i]:
                o, _ = env.reset()
                r, te, tr = 0.0, False, False
                pending[i] = False
            else:
                o, r, te, tr, sinfo = env.step(act[i])
                for k in TERMS:
                    assert info["reward_terms"][k][i] == sinfo["reward_terms"][k]
            np.testing.assert_array_equal(obs[i], o)
            assert rew[i] == r and term[i] == te and trunc[i] == tr
            if te or tr:
                pending[i] = True
                assert OUTCOME_CODES[int(info["outcome"][i])] == sinfo["outcome"]
                seen.add(sinfo["outcome"])
                for k in ("episode_return", "episode_length", "energy", "path_length"):
                    assert info[k][i] == sinfo[k]
    assert seen == {"success", "crash", "out_of_bounds", "timeout"}, seen


def test_gymnasium_and_sb3_checks_and_make_vec_env():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
    from stable_baselines3.common.env_util import make_vec_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*symmetric and normalized")
        check_env(UrbanFlow3DEnv(FLOW), skip_render_check=True)
    sb3_check_env(UrbanFlow3DEnv(FLOW, "paper"), warn=True)
    venv = make_vec_env("uavflow/UrbanFlow3D-v0", n_envs=3, seed=0,
                        env_kwargs={"flow": FLOW, "config": "default"})
    obs = venv.reset()
    assert obs.shape == (3, 23)
    for _ in range(50):
        obs, rew, done, infos = venv.step(np.stack([venv.action_space.sample()] * 3))
        assert np.isfinite(obs).all() and np.isfinite(rew).all()


def test_registration_spaces_and_errors():
    env = gym.make("uavflow/UrbanFlow3D-v0", flow=FLOW, config="paper")
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (16,) and env.observation_space.contains(obs)
    assert env.action_space.shape == (3,)
    venv = gym.make_vec("uavflow/UrbanFlow3D-v0", num_envs=4,
                        vectorization_mode="vector_entry_point", flow=FLOW)
    assert isinstance(venv.unwrapped, UrbanFlow3DVectorEnv)
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (4, 23)
    single = UrbanFlow3DEnv(FLOW)
    with pytest.raises(UavflowError, match="after the episode ended"):
        single.step(np.zeros(3, np.float32))
    single.reset(seed=0)
    with pytest.raises(UavflowError, match="finite"):
        single.step(np.array([np.nan, 0, 0], np.float32))
    with pytest.raises(UavflowError, match="no renderer"):
        UrbanFlow3DEnv(FLOW, render_mode="rgb_array").render()


@pytest.mark.parametrize("preset", ["paper", "default", "body"])
def test_observations_stay_in_the_space(preset):
    venv = UrbanFlow3DVectorEnv(64, FLOW, preset)
    obs, _ = venv.reset(seed=1)
    space = venv.single_observation_space
    rng = np.random.default_rng(2)
    for _ in range(200):
        obs, *_ = venv.step(rng.uniform(-1, 1, (64, 3)).astype(np.float32)
                            * venv.single_action_space.high)
        assert all(space.contains(o) for o in obs)


def test_body_model_matches_the_quadratic_drag_closed_form():
    # Still air, thrust T/m = a along x from rest: v = V_t tanh(t / tau), V_t = sqrt(a/kappa),
    # tau = 1/sqrt(a kappa), x = ln cosh(t / tau) / kappa.
    still = _record(lambda X, Y, Z, T: (0 * X, 0 * X, 0 * X))
    a, kappa, T = 2.0, 0.4, 1.5
    s = _advance((0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), a, 0.0, 0.0, T, 256, still,
                 kappa=kappa)
    vt, tau = math.sqrt(a / kappa), 1.0 / math.sqrt(a * kappa)
    assert s[4] == pytest.approx(vt * math.tanh(T / tau), abs=1e-10)
    assert s[0] == pytest.approx(math.log(math.cosh(T / tau)) / kappa, abs=1e-10)
    # Order 4 holds for the body model too (a smooth, nonlinear right-hand side).
    rot = _record(lambda X, Y, Z, T: (-0.8 * Z * (1 + 0.3 * T), 0.2 * (Y - 2) * (1 + 0.3 * T),
                                      0.8 * X * (1 + 0.3 * T)))
    s0 = (1.0, 2.0, 0.5, 0.3, 0.2, 0.1, -0.1, 0.4)
    ref = _advance(s0, 1.2, 0.5, -0.4, 1.0, 2048, rot, kappa=kappa)
    errs = [np.abs(_advance(s0, 1.2, 0.5, -0.4, 1.0, n, rot, kappa=kappa) - ref).max()
            for n in (2, 4, 8, 16)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all((orders > 3.6) & (orders < 4.4)), (errs, orders)


def test_body_reaches_its_terminal_velocity_in_a_uniform_crossflow():
    # Full thrust across a uniform wind u0: the air-relative velocity tends to V_t along the
    # heading, so the ground velocity to (u0, 0, V_t). Along the thrust the error decays at
    # 2 kappa V_t, across it at kappa V_t = 3.5: after 40 steps of 0.1 by exp(-14).
    flow = paper_geometry_flow3d("uniform", u0=1.0, buildings=False, frames=2)
    body = {"frontal_area": 0.5}  # kappa = 4
    env = UrbanFlow3DEnv(flow, EnvConfig3D.preset("body", dt=0.1, max_steps=40, body=body))
    kappa = env.config.body.kappa
    assert kappa == pytest.approx(4.0)
    env.reset(seed=0, options={"start": (-1.8, 1.5, -1.8), "target": (3.9, 2.9, 1.9),
                               "heading": math.pi / 2})
    infos = _episode(env, (3.0, 0.0, 0.0))
    assert infos[-1][2]["outcome"] == "timeout"
    fs = env.core.fs[0]
    vt = math.sqrt(3.0 / kappa)
    np.testing.assert_allclose([fs[K3.F_VX], fs[K3.F_VY], fs[K3.F_VZ]], [1.0, 0.0, vt],
                               atol=5e-6)
    obs = env.core.obs[0]  # motion sensors: airspeed (forward, lateral, up), then ground
    np.testing.assert_allclose(obs[16:22], [vt, 0.0, 0.0, vt, -1.0, 0.0], atol=5e-6)
    assert infos[-1][2]["reward_terms"]["energy"] == pytest.approx(-0.2 * vt, rel=1e-5)
