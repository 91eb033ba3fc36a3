"""The single urban env: Gymnasium/SB3 conformance, config, outcomes, infos, properties."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import uavflow  # noqa: F401  (registers the envs)
from uavflow.envs import TERMS, EnvConfig, UrbanFlowEnv, UrbanFlowVectorEnv
from uavflow.envs.config import DEFAULT_CHANGES
from uavflow.envs.kernel import F_X, F_Y
from uavflow.envs.testing import paper_geometry_flow
from uavflow.errors import ConfigError, UavflowError
from uavflow.flow.dataset import save_flow

FLOW = paper_geometry_flow("waves")
OUTCOME_NAMES = {"success", "crash", "out_of_bounds", "timeout"}
END_KEYS = {"outcome", "episode_return", "episode_length", "energy", "path_length",
            "flight_time"}


def test_gymnasium_check_env():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker must not even warn, except that the
        # action box is in physical units (a, omega_dot), not normalised to [-1, 1]
        warnings.filterwarnings("ignore", message=".*symmetric and normalized")
        check_env(UrbanFlowEnv(FLOW), skip_render_check=True)


def test_sb3_check_env_and_ppo_runs():
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_checker import check_env

    env = UrbanFlowEnv(FLOW, "paper")
    check_env(env, warn=True)
    model = PPO("MlpPolicy", env, n_steps=512, batch_size=128, n_epochs=1, seed=0, device="cpu")
    model.learn(2048)
    assert model.num_timesteps >= 2048


def test_registration_make_and_make_vec():
    env = gym.make("uavflow/UrbanFlow-v0", flow=FLOW, config="paper")
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    venv = gym.make_vec("uavflow/UrbanFlow-v0", num_envs=3, vectorization_mode="vector_entry_point",
                        flow=FLOW)
    assert isinstance(venv.unwrapped, UrbanFlowVectorEnv) and venv.num_envs == 3
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (3, 17)


def test_motion_sensors_report_the_state_in_the_heading_frame():
    from gymnasium.utils.env_checker import check_env

    from uavflow.envs.kernel import F_OM, F_T, F_TH, F_VX, F_VY
    from uavflow.flow.sampler import FlowSampler

    cfg = EnvConfig.preset("paper", sensors={"motion": True}, start_frames=(0, 20))
    env = UrbanFlowEnv(FLOW, cfg)
    assert env.observation_space.shape == (17,)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*symmetric and normalized")
        check_env(env, skip_render_check=True)
    plain = UrbanFlowEnv(FLOW, EnvConfig.preset("paper", start_frames=(0, 20)))
    sampler = FlowSampler(FLOW, env.core.time_mode)
    rng = np.random.default_rng(3)
    obs, _ = env.reset(seed=5)
    ref, _ = plain.reset(seed=5)
    checked = 0
    for _ in range(300):
        fs = env.core.fs[0]
        th, vx, vy = fs[F_TH], fs[F_VX], fs[F_VY]
        fu, fv = sampler.velocity(np.array([fs[F_X]]), np.array([fs[F_Y]]), np.array([fs[F_T]]))
        gx, gy = vx + fu[0], vy + fv[0]
        c, s = math.cos(th), math.sin(th)
        expect = [vx * c + vy * s, vy * c - vx * s, gx * c + gy * s, gy * c - gx * s, fs[F_OM]]
        np.testing.assert_allclose(obs[12:], expect, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(obs[:12], ref)  # the first 12 are the plain observation
        assert env.observation_space.contains(obs)
        checked += 1
        action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        obs, _, term, trunc, _ = env.step(action)
        ref, *_ = plain.step(action)
        if term or trunc:
            obs, _ = env.reset()
            ref, _ = plain.reset()
    assert checked == 300


def test_single_envs_on_one_record_share_its_packed_flow():
    # SB3's DummyVecEnv makes N single envs: they must not hold N copies of the record.
    envs = [gym.make("uavflow/UrbanFlow-v0", flow=FLOW).unwrapped for _ in range(3)]
    assert envs[0].core.uv is envs[1].core.uv is envs[2].core.uv
    other = UrbanFlowEnv(paper_geometry_flow("waves"))
    assert other.core.uv is not envs[0].core.uv
    np.testing.assert_array_equal(other.core.uv, envs[0].core.uv)


def test_default_flow_is_the_builtin_training_record(monkeypatch, tmp_path):
    builtin = pytest.importorskip("uavflow.flow.builtin")
    path = tmp_path / "train.nc"
    save_flow(FLOW.to_dataset(), path)
    asked = []
    monkeypatch.setattr(builtin, "default_flow_path",
                        lambda split="train", **kw: asked.append(split) or path)
    env = gym.make("uavflow/UrbanFlow-v0")
    assert asked == ["train"] and env.unwrapped.flow.path == path
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_real_default_flow():
    # Generates the built-in records on a fresh machine (about a minute, once per cache).
    from uavflow.flow.builtin import default_flow_path

    path = default_flow_path("train", progress=False)
    assert default_flow_path("heldout", progress=False).exists()
    env = gym.make("uavflow/UrbanFlow-v0", config="paper")
    assert env.unwrapped.flow.path == path
    env.reset(seed=0)
    for _ in range(200):
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        if term or trunc:
            env.reset()


def test_presets_and_config_errors():
    paper, default = EnvConfig.preset("paper"), EnvConfig.preset("default")
    r = paper.reward
    assert (r.transition, r.obstacle, r.obstacle_decay, r.free_space, r.free_distance) == (
        8.0, 3.0, 25.0, 0.2, 2.0)
    assert (r.control_bonus, r.accel_penalty, r.angular_accel_penalty, r.step, r.energy) == (
        0.3, 0.2, 0.5, -0.2, 0.2)
    assert (r.success, r.out_of_bounds, r.crash, paper.target_radius) == (50, -20, -60, 0.2)
    assert paper.start_area.x == (-1.8, -1.0) and paper.target_area.x == (2.2, 3.8)
    assert paper.max_steps == 80 and paper.speed_cap_factor == 1.4
    # default differs from paper exactly where DEFAULT_CHANGES says.
    diff = {f"{sec}.{k}" for sec in ("sensors", "reward")
            for k, v in getattr(default, sec).model_dump().items()
            if getattr(paper, sec).model_dump()[k] != v}
    top = {k for k, v in default.model_dump().items()
           if k not in ("sensors", "reward") and paper.model_dump()[k] != v}
    assert diff | top == set(DEFAULT_CHANGES)
    assert EnvConfig.preset("paper", reward={"crash": -80.0}).reward.crash == -80.0
    with pytest.raises(ConfigError):
        EnvConfig.load({"rewards": {}})  # unknown key
    with pytest.raises(ConfigError):
        EnvConfig.preset("nope")
    with pytest.raises(ConfigError):
        EnvConfig.load({"reward": {"free_distance": 3.0}})  # beyond the sensor range
    with pytest.raises(ConfigError, match="overlaps a building"):
        UrbanFlowEnv(FLOW, {"start_area": {"x": (-0.5, 0.0), "y": (0.2, 0.5)}})
    with pytest.raises(ConfigError, match="speed_cap"):
        UrbanFlowEnv(paper_geometry_flow("still"))
    with pytest.raises(ConfigError, match="start_frames"):
        UrbanFlowEnv(FLOW, {"start_frames": (0, 1000)})


def test_step_after_end_raises_and_invalid_actions():
    env = UrbanFlowEnv(FLOW)
    with pytest.raises(UavflowError, match="reset"):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    with pytest.raises(UavflowError, match="finite"):
        env.step(np.array([np.nan, 0.0]))
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(np.array([3.0, 0.0], np.float32))
        done = term or trunc
    with pytest.raises(UavflowError, match="after the episode ended"):
        env.step(np.zeros(2, np.float32))
    env.reset()
    env.step(np.zeros(2, np.float32))


def test_seed_fixes_episodes_and_options_override():
    env = UrbanFlowEnv(FLOW, {"start_frames": (5, 9)})
    firsts = []
    for _ in range(2):
        obs0, info0 = env.reset(seed=42)
        _, info1 = env.reset()
        firsts.append((obs0, info0["start_frame"], info1["target"]))
    np.testing.assert_array_equal(firsts[0][0], firsts[1][0])
    assert firsts[0][1] == firsts[1][1] and 5 <= firsts[0][1] < 9
    np.testing.assert_array_equal(firsts[0][2], firsts[1][2])
    assert info1["episode_index"] == 1
    obs, info = env.reset(seed=1, options={"start": (-1.5, 0.5), "target": (3.0, 0.5),
                                           "heading": 0.0, "frame": 2})
    assert info["start_frame"] == 2 and tuple(info["start"]) == (-1.5, 0.5)
    assert obs[0] == 0.0 and obs[1] == 0.0 and obs[2] == pytest.approx(4.5)
    assert obs[7] == pytest.approx(1.25)  # building 1's left face straight ahead
    with pytest.raises(UavflowError, match="unknown reset option"):
        env.reset(options={"begin": (0, 0)})


def _run_episode(env: UrbanFlowEnv, actions: np.ndarray) -> tuple[list, dict]:
    infos, k = [], 0
    while True:
        obs, r, term, trunc, info = env.step(actions[k % len(actions)])
        k += 1
        assert env.observation_space.contains(obs), obs
        assert math.isfinite(r)
        assert sum(info["reward_terms"].values()) == pytest.approx(r, abs=1e-9)
        assert set(info["reward_terms"]) == set(TERMS)
        infos.append((term, trunc, info))
        if term or trunc:
            return infos, info


def test_each_outcome_with_its_reward():
    env = UrbanFlowEnv(FLOW, "paper")
    hover = UrbanFlowEnv(paper_geometry_flow("still"), {"speed_cap": 1.0})
    cases = {  # expected outcome: (env, start, target, heading, action)
        "crash": (env, (-1.0, 0.5), (3.0, 0.5), 0.0, (3.0, 0.0)),
        "out_of_bounds": (env, (-1.5, 0.3), (3.0, 0.5), -math.pi / 2, (3.0, 0.0)),
        "success": (env, (2.5, 1.0), (2.5, 1.05), 0.0, (0.0, 0.0)),
        "timeout": (hover, (-1.5, 2.0), (3.0, 2.0), math.pi, (0.0, 0.0)),
    }
    for expected, (env, start, target, heading, action) in cases.items():
        env.reset(seed=0, options={"start": start, "target": target, "heading": heading})
        steps, info = _run_episode(env, np.array([action], np.float32))
        assert info["outcome"] == expected
        assert END_KEYS <= set(info)
        assert info["episode_length"] == len(steps)
        assert info["flight_time"] == pytest.approx(len(steps) * env.core.dt)
        term, trunc, _ = steps[-1]
        assert (term, trunc) == ((False, True) if expected == "timeout" else (True, False))
        bonus = {"success": 50.0, "crash": -60.0, "out_of_bounds": -20.0, "timeout": 0.0}
        assert info["reward_terms"]["terminal"] == bonus[expected]
        assert all("outcome" not in i for _, _, i in steps[:-1])
        assert info["episode_return"] == pytest.approx(
            sum(sum(i["reward_terms"].values()) for _, _, i in steps))


def test_reward_terms_match_their_definitions():
    env = UrbanFlowEnv(FLOW, "default")
    obs, _ = env.reset(seed=5, options={"start": (-1.5, 0.6), "target": (3.0, 0.6),
                                        "heading": 0.0})
    d_prev = obs[2]
    a, wd = 1.5, -0.3
    obs, r, *_, info = env.step(np.array([a, wd], np.float32))
    t = info["reward_terms"]
    fs = env.core.fs[0]
    rays = obs[3:12]
    assert t["transition"] == pytest.approx(8.0 * (d_prev - obs[2]), rel=1e-5)
    assert t["obstacle"] == pytest.approx(-3.0 * math.exp(-25.0 * rays.min()), rel=1e-5)
    assert t["control"] == pytest.approx(0.3 / (1 + a + 0.3) - 0.2 * a - 0.5 * 0.3, rel=1e-6)
    assert t["step"] == -0.2
    speed = math.hypot(fs[3], fs[4])
    assert t["energy"] == pytest.approx(-0.2 * speed)
    assert rays[4] < 2.0 and t["free_space"] == 0.0  # building 1 ahead, within 2.0
    order = [4, 3, 5, 2, 6, 1, 7, 0, 8]  # ties go to the ray nearest straight ahead
    best = max(order, key=lambda k: (rays[k], -order.index(k)))
    assert t["best_direction"] == pytest.approx(0.1 * math.cos(2 * math.pi * (best - 4) / 9))
    assert r == pytest.approx(sum(t.values()))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**40), preset=st.sampled_from(["paper", "default"]),
       scale=st.floats(0.0, 1.5), bias=st.floats(-1.0, 1.0))
def test_property_observations_inside_spaces_and_one_outcome(seed, preset, scale, bias):
    env = UrbanFlowEnv(FLOW, preset)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        actions = (bias + scale * rng.normal(size=(90, 2))) * env.action_space.high
        steps, info = _run_episode(env, actions.astype(np.float32))
        outcomes = [i.get("outcome") for _, _, i in steps if "outcome" in i]
        assert len(outcomes) == 1 and outcomes[0] in OUTCOME_NAMES
        assert len(steps) <= 80
        assert info["energy"] >= 0 and info["path_length"] >= 0
        with pytest.raises(UavflowError):
            env.step(np.zeros(2, np.float32))
        env.reset()


def test_observations_stay_in_the_space_on_a_fast_flow():
    flow = paper_geometry_flow("uniform", u0=4.0, v0=-1.0, buildings=False)
    env = UrbanFlowEnv(flow, "default")
    for seed in range(20):
        env.reset(seed=seed)
        _run_episode(env, np.array([[3.0, 0.7]], np.float32))  # asserts obs in the space
