"""Rendering of the urban envs: SB3's own env factory, frames, modes, the vector env."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import uavflow  # noqa: F401  (registers the envs)
from uavflow.envs import EnvConfig, UrbanFlowEnv, UrbanFlowVectorEnv
from uavflow.envs import render as R
from uavflow.envs.kernel import F_TX, F_TY, F_X, F_Y
from uavflow.envs.testing import paper_geometry_flow
from uavflow.errors import UavflowError

# Enough frames for whole 80-step episodes without wrapping the record in time.
FLOW = paper_geometry_flow("waves", frames=100)
SHORT = EnvConfig.preset("default", max_steps=8)  # a timeout (and an autoreset) within 9 steps
ACTION = np.array([2.0, 0.1], dtype=np.float32)


@pytest.fixture(autouse=True)
def _no_window(monkeypatch):
    """``human`` mode stays on Agg here, even on a machine with a display."""
    monkeypatch.setattr(R, "_GUI_BACKENDS", ())


def _pixel(env, x: float, y: float, frame: np.ndarray) -> np.ndarray:
    xmin, xmax, ymin, ymax = env.flow.bounds
    h, w, _ = frame.shape
    col = int((x - xmin) / (xmax - xmin) * w)
    row = int((ymax - y) / (ymax - ymin) * h)
    return frame[min(row, h - 1), min(col, w - 1)].astype(int)


@pytest.fixture
def one_torch_thread():
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_sb3_make_vec_env_vecnormalize_and_ppo_learn(one_torch_thread):
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    # SB3 passes render_mode="rgb_array" to gym.make: this raised before the envs rendered.
    venv = VecNormalize(make_vec_env("uavflow/UrbanFlow-v0", n_envs=2, seed=0,
                                     env_kwargs={"flow": FLOW, "config": "paper"}))
    assert venv.render_mode == "rgb_array"
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=128, n_epochs=1, seed=0,
                device="cpu")
    model.learn(2048)
    assert model.num_timesteps >= 2048
    images = venv.get_images()
    assert len(images) == 2 and all(im.dtype == np.uint8 and im.ndim == 3 for im in images)
    venv.close()


def test_gym_make_with_rgb_array_passes_the_env_checkers():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("uavflow/UrbanFlow-v0", flow=FLOW, render_mode="rgb_array")
    assert env.render_mode == "rgb_array"
    assert env.metadata["render_modes"] == ["human", "rgb_array"]
    assert env.metadata["render_fps"] == R.RENDER_FPS
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # as in test_env_urban: no warning but the action box's
        warnings.filterwarnings("ignore", message=".*symmetric and normalized")
        check_env(env.unwrapped)  # renders, and re-makes the env in every declared mode
    env.close()


def test_frame_shows_the_uav_and_target_and_changes_as_it_flies():
    env = UrbanFlowEnv(FLOW, render_mode="rgb_array")
    env.reset(seed=3)
    first = env.render()
    assert isinstance(first, np.ndarray) and first.dtype == np.uint8
    assert first.shape == (320, 640, 3)  # 640 wide, the domain's 2:1 aspect
    fs = env.core.fs[0]
    # The target is a gold disc, the UAV a white triangle around its position.
    r, g, b = _pixel(env, fs[F_TX], fs[F_TY], first)
    assert r > 200 and g > 150 and b < 80
    start = (fs[F_X], fs[F_Y])
    assert (_pixel(env, *start, first) > 240).all()
    for _ in range(6):
        env.step(ACTION)
    later = env.render()
    assert later.shape == first.shape
    assert np.abs(later.astype(int) - first).sum(-1).astype(bool).mean() > 0.01
    assert (_pixel(env, fs[F_X], fs[F_Y], later) > 240).all()  # the UAV moved there
    assert not (_pixel(env, *start, later) > 240).all()  # and left the start (a trail now)
    assert len(env._renderer.trail) == 7  # the start and six steps
    env.close()


def test_no_render_mode_renders_nothing_and_unknown_modes_are_refused():
    env = UrbanFlowEnv(FLOW)
    env.reset(seed=0)
    assert env.render() is None and env._renderer is None
    for cls, args in ((UrbanFlowEnv, (FLOW,)), (UrbanFlowVectorEnv, (2, FLOW))):
        with pytest.raises(UavflowError, match=r"no render mode 'ansi'.*'human', 'rgb_array'"):
            cls(*args, render_mode="ansi")


def test_human_mode_renders_on_reset_and_step_headless():
    import matplotlib.pyplot as plt

    env = UrbanFlowEnv(FLOW, render_mode="human")
    env.reset(seed=0)
    env.step(ACTION)
    assert env.render() is None
    fig = env._renderer._window[0]
    assert plt.fignum_exists(fig.number)
    image = np.asarray(fig.axes[0].images[0].get_array())
    assert image.shape == (320, 640, 3)
    env.close()
    assert not plt.fignum_exists(fig.number)


def test_vector_env_renders_sub_env_0_as_the_single_env_across_autoresets():
    vec = gym.make_vec("uavflow/UrbanFlow-v0", num_envs=3,
                       vectorization_mode="vector_entry_point", flow=FLOW, config=SHORT,
                       render_mode="rgb_array")
    assert isinstance(vec.unwrapped, UrbanFlowVectorEnv) and vec.render_mode == "rgb_array"
    single = UrbanFlowEnv(FLOW, SHORT, render_mode="rgb_array")
    vec.reset(seed=5)
    single.reset(seed=5)
    done = False
    frames = [vec.render()]
    np.testing.assert_array_equal(frames[0], single.render())
    for _ in range(10):  # the timeout at step 8, the autoreset at step 9
        vec.step(np.tile(ACTION, (3, 1)))
        if done:
            single.reset()
            done = False
        else:
            _, _, terminated, truncated, _ = single.step(ACTION)
            done = terminated or truncated
        frames.append(vec.render())
        np.testing.assert_array_equal(frames[-1], single.render())
    assert len(vec.unwrapped._renderer.trail) == 2  # a new trail after the autoreset
    assert len({f.tobytes() for f in frames}) == len(frames)
    vec.close()
