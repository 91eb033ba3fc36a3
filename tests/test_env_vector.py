"""The batched urban env: step-for-step equality with single envs, autoreset, infos."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from tests.lockstep import lockstep
from uavflow.envs import OUTCOMES, TERMS, EnvConfig, UrbanFlowEnv, UrbanFlowVectorEnv
from uavflow.envs.testing import paper_geometry_flow
from uavflow.envs.vector import OUTCOME_CODES
from uavflow.errors import UavflowError

FLOW = paper_geometry_flow("waves")
SLOW = paper_geometry_flow("waves", u0=0.2, amplitude=0.3)  # slow enough for timeouts




@pytest.mark.parametrize("preset,motion", [("paper", False), ("default", False),
                                           ("paper", True), ("default", True)])
def test_batched_matches_single_envs_step_for_step(preset, motion):
    n, steps, seed = 32, 400, 11
    # A wide target so that random flights succeed now and then.
    cfg = EnvConfig.preset(preset, target_radius=0.6, start_frames=(0, 20),
                           sensors={"motion": motion})
    venv = UrbanFlowVectorEnv(n, SLOW, cfg)
    singles = [UrbanFlowEnv(SLOW, cfg) for _ in range(n)]
    seen = set()
    for kind, i, info, sinfo, ended in lockstep(venv, singles, seed, steps, rng_seed=0):
        if kind == "reset":
            assert info["start_frame"][i] == sinfo["start_frame"]
            continue
        if kind == "autoreset":
            assert info["_start_frame"][i] and info["start_frame"][i] == sinfo["start_frame"]
            assert not info["_reward_terms"][i]
        else:
            for k in TERMS:
                assert info["reward_terms"][k][i] == sinfo["reward_terms"][k]
        assert bool(info.get("_outcome", np.zeros(n, bool))[i]) == ended
        if ended:
            name = OUTCOME_CODES[int(info["outcome"][i])]
            assert name == sinfo["outcome"]
            seen.add(name)
            for k in ("episode_return", "episode_length", "energy", "path_length",
                      "flight_time"):
                assert info[f"_{k}"][i] and info[k][i] == sinfo[k]
    assert seen == {"success", "crash", "out_of_bounds", "timeout"}, seen


def test_metadata_spaces_and_outcome_codes():
    venv = UrbanFlowVectorEnv(5, FLOW)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert venv.observation_space.shape == (5, 17) and venv.action_space.shape == (5, 2)
    assert venv.single_observation_space == UrbanFlowEnv(FLOW).observation_space
    assert OUTCOME_CODES == {1: "success", 2: "crash", 3: "out_of_bounds", 4: "timeout"}
    assert OUTCOMES[0] == "running" and venv.outcome_names == OUTCOME_CODES
    with pytest.raises(UavflowError, match="before reset"):
        venv.step(np.zeros((5, 2)))


def test_reset_seeds_lists_and_masks():
    venv = UrbanFlowVectorEnv(4, FLOW)
    a, _ = venv.reset(seed=[7, 8, 9, 10])
    b, _ = venv.reset(seed=7)
    np.testing.assert_array_equal(a, b)
    c, info = venv.reset()  # every sub-env moves to its next episode
    assert not np.array_equal(a, c) and np.all(info["episode_index"] == 1)
    mask = np.array([True, False, True, False])
    d, info = venv.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(d[~mask], c[~mask])
    assert list(info["episode_index"]) == [2, 1, 2, 1]
    np.testing.assert_array_equal(info["_episode_index"], mask)
    e, _ = venv.reset(seed=7, options={"start": (-1.5, 0.5), "heading": 0.0})
    assert np.all(e[:, 0] == 0.0) and np.all(e[:, 7] == e[0, 7])
    with pytest.raises(UavflowError, match="reset_mask"):
        venv.reset(options={"reset_mask": [True]})
    with pytest.raises(UavflowError, match="seeds"):
        venv.reset(seed=[1, 2])


def test_unseeded_reset_is_random_but_valid():
    venv = UrbanFlowVectorEnv(8, FLOW)
    obs, _ = venv.reset()
    assert venv.observation_space.contains(obs)
    assert len({float(o[2]) for o in obs}) == 8
