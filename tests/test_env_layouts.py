"""The urban envs over several layouts: seeded layout draws, each layout's buildings, flow and
areas, the ``layout`` override, and the refusals (grids, areas, memory)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_rgb

from tests.env_golden import PRESETS, rollout
from tests.lockstep import habit_actions, lockstep
from uavflow.envs import TERMS, EnvConfig, UrbanFlowEnv, UrbanFlowVectorEnv
from uavflow.envs import kernel as K
from uavflow.envs.layouts import EnvLayout
from uavflow.envs.testing import PAPER_BUILDINGS, paper_geometry_flow
from uavflow.errors import ConfigError, UavflowError

GOLDEN = Path(__file__).parent / "data" / "env_rollout_pre_layouts.npz"

SLOW = {"u0": 0.2, "amplitude": 0.3}  # slow enough for timeouts (as test_env_vector)
# Three layouts of one grid: the paper's buildings; one tall building in the middle; a
# building where the config's target area is, so this layout brings its own areas.
TALL = np.array([[0.5, 1.0, 0.0, 2.0]])
FAR = np.array([[-0.5, 0.0, 0.0, 0.6], [2.6, 3.0, 0.0, 1.0]])
A = paper_geometry_flow("waves", **SLOW)
B = paper_geometry_flow("waves", buildings=TALL, u0=0.3, amplitude=0.2)
C = paper_geometry_flow("waves", buildings=FAR, u0=0.25, amplitude=0.3, v0=0.05)
C_START, C_TARGET = ((-1.5, -1.0), (1.5, 2.0)), ((2.5, 3.5), (1.5, 2.5))
LAYOUTS = [EnvLayout(A, name="paper"), EnvLayout(B, name="tall"),
           EnvLayout(C, start_area=C_START, target_area=C_TARGET, name="far")]




def _rollout(venv: UrbanFlowVectorEnv, steps: int, seed: int = 3):
    """Observations, rewards, terminations and reward terms of a seeded random rollout."""
    rng = np.random.default_rng(0)
    high = venv.single_action_space.high
    base = rng.uniform([-0.1, -0.5], [0.5, 0.5], (venv.num_envs, 2))
    obs, info = venv.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, rew, term, trunc, info = venv.step(habit_actions(rng, base, high))
        out += [obs, rew, term, trunc, *(info["reward_terms"][k] for k in TERMS)]
    return out


@pytest.mark.parametrize("preset", PRESETS)
def test_one_record_flies_exactly_as_before_layouts(preset):
    # The rollout the code before layouts produced (tests/env_golden.py), bit for bit.
    with np.load(GOLDEN) as golden:
        want = {k.split("/", 1)[1]: golden[k] for k in golden if k.startswith(f"{preset}/")}
    got = rollout(preset)
    assert set(got) == set(want)
    for k, v in want.items():
        np.testing.assert_array_equal(got[k], v, err_msg=k)


@pytest.mark.parametrize("preset", ["paper", "default", "head_vel"])
def test_one_layout_and_twins_fly_as_the_plain_record(preset):
    # One layout is the plain record; two copies of it draw the layout (draw 6, after the
    # others), which must leave every other draw, observation and reward as it was.
    cfg = EnvConfig.preset(preset, target_radius=0.6, start_frames=(0, 20))
    plain = _rollout(UrbanFlowVectorEnv(16, A, cfg), 200)
    one = _rollout(UrbanFlowVectorEnv(16, [EnvLayout(A, name="a")], cfg), 200)
    twins = UrbanFlowVectorEnv(16, [EnvLayout(A, name="a"), EnvLayout(A, name="b")], cfg)
    two = _rollout(twins, 200)
    for want, got1, got2 in zip(plain, one, two, strict=True):
        np.testing.assert_array_equal(got1, want)
        np.testing.assert_array_equal(got2, want)
    assert set(twins.core.ist[:, K.I_LAYOUT]) == {0, 1}  # both were flown


@pytest.mark.parametrize("preset", ["default", "head_vel"])
def test_vector_sub_env_is_the_single_env_across_autoresets(preset):
    n, steps, seed = 12, 300, 5
    cfg = EnvConfig.preset(preset, target_radius=0.6, start_frames=(0, 20))
    venv = UrbanFlowVectorEnv(n, LAYOUTS, cfg)
    singles = [UrbanFlowEnv(LAYOUTS, cfg) for _ in range(n)]
    assert venv.layout_names == singles[0].layout_names == ("paper", "tall", "far")
    flown = set()
    for kind, i, info, sinfo, ended in lockstep(venv, singles, seed, steps, rng_seed=1):
        if kind == "reset":
            assert info["layout"][i] == sinfo["layout"]
        elif kind == "autoreset":
            assert info["_layout"][i] and info["layout"][i] == sinfo["layout"]
            flown.add(sinfo["layout"])
        if ended:
            assert info["_layout"][i] and info["layout"][i] == sinfo["layout"]
            assert info["layout"][i] == singles[i].core.ist[0, K.I_LAYOUT]
    assert flown == {0, 1, 2}


def test_layout_draws_are_uniform_seeded_and_independent_of_the_policy():
    cfg = EnvConfig.preset("default", max_steps=3)
    tables = []
    for actions in (np.zeros(2), np.array([3.0, 0.7])):  # two policies
        venv = UrbanFlowVectorEnv(64, LAYOUTS, cfg)
        venv.reset(seed=9)
        ist = venv.core.ist
        table = {}
        for _ in range(40):
            for i in range(64):
                table[(i, int(ist[i, K.I_EPISODE]))] = int(ist[i, K.I_LAYOUT])
            venv.step(np.broadcast_to(actions, (64, 2)))
        tables.append(table)
    a, b = tables
    common = set(a) & set(b)
    assert len(common) > 500
    assert all(a[k] == b[k] for k in common)
    counts = np.bincount(list(a.values()), minlength=3)
    assert counts.min() > 0.27 * counts.sum(), counts  # 1/3 each


def test_every_reset_draws_the_layout_from_seed_and_episode_only():
    env = UrbanFlowEnv(LAYOUTS, "default")
    first = [env.reset(seed=4)[1]["layout"]] + [env.reset()[1]["layout"] for _ in range(30)]
    again = [env.reset(seed=4)[1]["layout"]] + [env.reset()[1]["layout"] for _ in range(30)]
    assert first == again and set(first) == {0, 1, 2}
    uniforms = [K.uniform(K.seed_to_u64(4), e, K.D_LAYOUT) for e in range(31)]
    assert first == [min(int(u * 3), 2) for u in uniforms]


def test_starts_and_targets_lie_in_the_layouts_own_areas():
    cfg = EnvConfig.preset("default")
    venv = UrbanFlowVectorEnv(600, LAYOUTS, cfg)
    _, info = venv.reset(seed=0)
    lay, start, target = info["layout"], info["start"], info["target"]
    for k in range(3):
        own = lay == k
        assert own.sum() > 100
        (sx0, sx1), (sy0, sy1) = C_START if k == 2 else (cfg.start_area.x, cfg.start_area.y)
        (tx0, tx1), (ty0, ty1) = C_TARGET if k == 2 else (cfg.target_area.x, cfg.target_area.y)
        assert ((start[own, 0] >= sx0) & (start[own, 0] <= sx1)).all()
        assert ((start[own, 1] >= sy0) & (start[own, 1] <= sy1)).all()
        assert ((target[own, 0] >= tx0) & (target[own, 0] <= tx1)).all()
        assert ((target[own, 1] >= ty0) & (target[own, 1] <= ty1)).all()
    assert (start[lay == 2, 1] > 1.4).all() and (start[lay != 2, 1] < 1.1).all()


def test_layout_override_by_index_or_name_redraws_in_that_layout():
    env = UrbanFlowEnv(LAYOUTS, "default")
    seed = next(s for s in range(100) if env.reset(seed=s)[1]["layout"] == 0)
    obs, free = env.reset(seed=seed)
    obs_same, same = env.reset(seed=seed, options={"layout": 0})
    np.testing.assert_array_equal(obs_same, obs)
    # The same draws in the tall layout (the same areas): the same start and target.
    obs_tall, tall = env.reset(seed=seed, options={"layout": "tall"})
    assert tall["layout"] == 1 and env.core.ist[0, K.I_LAYOUT] == 1
    np.testing.assert_array_equal(tall["start"], free["start"])
    np.testing.assert_array_equal(tall["target"], free["target"])
    assert tall["start_frame"] == free["start_frame"]
    _, far = env.reset(seed=seed, options={"layout": 2})
    assert C_START[1][0] <= far["start"][1] <= C_START[1][1]
    assert env.reset()[1]["episode_index"] == 1  # the next episode draws its layout again
    venv = UrbanFlowVectorEnv(4, LAYOUTS, "default")
    _, info = venv.reset(seed=0, options={"layout": 1})
    assert (info["layout"] == 1).all()
    _, info = venv.reset(options={"layout": [0, 1, 2, 2]})
    np.testing.assert_array_equal(info["layout"], [0, 1, 2, 2])
    for bad, msg in ((3, r"layout must be in \[0, 3\)"), ("nowhere", "unknown layout"),
                     (0.5, "layout index or name")):
        with pytest.raises(UavflowError, match=msg):
            env.reset(options={"layout": bad})


def _posed(env, layout: int, start, heading: float):
    return env.reset(seed=0, options={"layout": layout, "start": start, "heading": heading})


def test_rays_see_the_current_layouts_buildings():
    env = UrbanFlowEnv(LAYOUTS, "paper")
    ahead = 3 + 4  # the ray straight ahead
    obs_a, _ = _posed(env, 0, (0.0, 1.5), 0.0)
    obs_b, _ = _posed(env, 1, (0.0, 1.5), 0.0)
    assert obs_a[ahead] == pytest.approx(env.config.sensors.range)  # over the paper's
    assert obs_b[ahead] == pytest.approx(0.5)  # the tall building's face at x = 0.5
    obs_c, _ = _posed(env, 2, (-1.0, 0.3), 0.0)
    assert obs_c[ahead] == pytest.approx(0.5)  # the far layout's first building at x = -0.5


def test_crashes_are_judged_on_the_current_layouts_buildings():
    still = paper_geometry_flow("still")
    tall = paper_geometry_flow("still", buildings=TALL)
    cfg = EnvConfig.preset("paper", speed_cap=3.0, initial_speed=1.0)
    env = UrbanFlowEnv([EnvLayout(still, name="paper"), EnvLayout(tall, name="tall")], cfg)
    outcomes = {}
    for layout in (0, 1):
        _posed(env, layout, (0.0, 1.5), 0.0)
        for _ in range(40):
            _, _, term, trunc, info = env.step(np.array([3.0, 0.0]))
            if term or trunc:
                outcomes[layout] = (info["outcome"], info["layout"], env.core.fs[0, K.F_X])
                break
    assert outcomes[1][:2] == ("crash", 1) and outcomes[1][2] < 1.0
    assert outcomes[0][:2] == ("out_of_bounds", 0)  # over the paper's buildings to x = 4


def test_privileged_state_and_motion_sensors_read_the_layouts_flow():
    slow = paper_geometry_flow("uniform", u0=0.5)
    fast = paper_geometry_flow("uniform", u0=1.5, buildings=TALL)
    venv = UrbanFlowVectorEnv(2, [EnvLayout(slow, name="slow"), EnvLayout(fast, name="fast")],
                              "default")
    obs, _ = venv.reset(seed=0, options={"layout": [0, 1], "start": (-1.5, 0.5),
                                         "heading": 0.0})
    priv = venv.privileged_state()
    np.testing.assert_allclose(priv[:, 2], [0.5, 1.5], rtol=1e-6)  # flow along the heading
    np.testing.assert_allclose(obs[:, 3 + 9 + 2], [0.5, 1.5], rtol=1e-6)  # ground speed


def test_render_draws_the_current_layouts_buildings():
    from uavflow.plots.style import BUILDING_COLOUR

    env = UrbanFlowEnv(LAYOUTS, "default", render_mode="rgb_array")
    building = np.array(to_rgb(BUILDING_COLOUR)) * 255
    frames = []
    for layout in (0, 1, 0):  # the figure follows the layout back and forth
        env.reset(seed=0, options={"layout": layout})
        frames.append(env.render())
    xmin, xmax, ymin, ymax = env.flow.bounds

    def is_building(frame, x, y):
        h, w, _ = frame.shape
        r, c = int((ymax - y) / (ymax - ymin) * h), int((x - xmin) / (xmax - xmin) * w)
        patch = frame[r - 2:r + 3, c - 2:c + 3].reshape(-1, 3).astype(float)
        return np.median(np.abs(patch - building).max(axis=1)) < 20

    assert is_building(frames[1], 0.75, 1.5) and not is_building(frames[1], 0.0, 0.5)
    for frame in (frames[0], frames[2]):
        assert is_building(frame, 0.0, 0.5) and not is_building(frame, 0.75, 1.5)


def test_layouts_come_from_family_style_records_and_areas():
    lay = EnvLayout(C, start_area=C_START, target_area={"x": (2.5, 3.5), "y": (1.5, 2.5)},
                    name="far")
    assert lay.start_area.x == (-1.5, -1.0) and lay.target_area.y == (1.5, 2.5)
    env = UrbanFlowVectorEnv(2, [A, B])  # records alone: named by position
    assert env.layout_names == ("layout 0", "layout 1")
    assert UrbanFlowEnv(A).layout_names == ("flow",)
    with pytest.raises(ConfigError, match="distinct"):
        UrbanFlowVectorEnv(2, [EnvLayout(A, name="x"), EnvLayout(B, name="x")])
    with pytest.raises(ConfigError, match="at least one layout"):
        UrbanFlowVectorEnv(2, [])


def test_layouts_of_another_grid_are_refused_naming_the_layout():
    for other, what in ((paper_geometry_flow("waves", spacing=0.2), "grid"),
                        (paper_geometry_flow("waves", frames=30), "frames"),
                        (paper_geometry_flow("waves", dt=0.1), "frame spacing")):
        with pytest.raises(ConfigError, match=f"layout 'odd' does not share layout 'paper'"
                                              f"'s {what}") as err:
            UrbanFlowVectorEnv(2, [EnvLayout(A, name="paper"), EnvLayout(other, name="odd")])
        assert "\n" not in str(err.value)


def test_areas_over_a_layouts_buildings_are_refused_naming_the_layout():
    with pytest.raises(ConfigError, match=r"target_area .* \(layout 'far'\) overlaps a "
                                          "building"):
        UrbanFlowVectorEnv(2, [EnvLayout(A, name="paper"), EnvLayout(C, name="far")])
    with pytest.raises(ConfigError, match=r"start_area .* \(layout 'tall'\) overlaps"):
        UrbanFlowVectorEnv(2, [EnvLayout(A, name="paper"),
                               EnvLayout(B, start_area=((0.0, 0.6), (0.5, 1.0)), name="tall")])
    with pytest.raises(ConfigError, match=r"\(layout 'tall'\) is not inside the flow domain"):
        UrbanFlowVectorEnv(2, [EnvLayout(B, target_area=((3.0, 5.0), (0.5, 1.0)),
                                         name="tall")])


def test_memory_budget_refuses_too_many_layouts_naming_the_total():
    one = 2 * 4 * A.u.size  # bytes of one layout's packed (u, v)
    UrbanFlowVectorEnv(2, LAYOUTS, max_flow_bytes=3 * one)  # exactly fits
    with pytest.raises(ConfigError, match=r"3 layouts need .* GiB of packed velocity .*"
                                          r"max_flow_bytes") as err:
        UrbanFlowVectorEnv(2, LAYOUTS, max_flow_bytes=3 * one - 1)
    assert "\n" not in str(err.value)
    UrbanFlowVectorEnv(2, A, max_flow_bytes=1)  # one record: shared, as it always was


def test_stacked_velocity_is_each_records_packed_copy():
    from uavflow.envs.dynamics import packed_velocity

    venv = UrbanFlowVectorEnv(2, LAYOUTS)
    for k, lay in enumerate(LAYOUTS):
        np.testing.assert_array_equal(venv.core.uvs[k], packed_velocity(lay.flow, ("u", "v")))
        np.testing.assert_array_equal(venv.core.rects_l[k, :venv.core.counts[k, 0]],
                                      lay.flow.obstacles)
    assert venv.core.counts[:, 0].tolist() == [len(PAPER_BUILDINGS), 1, 2]


def test_planner_baseline_refuses_an_env_over_several_layouts():
    from uavflow.evaluate.baselines import make_baseline

    with pytest.raises(UavflowError, match="plans on one layout; this env flies 3"):
        make_baseline("planner", UrbanFlowVectorEnv(2, LAYOUTS))
    make_baseline("straight", UrbanFlowVectorEnv(2, LAYOUTS))


def test_evaluation_reports_each_episodes_layout_and_rates_per_layout_and_pooled():
    from uavflow.evaluate.baselines import make_baseline
    from uavflow.flights.runner import run_episodes
    from uavflow.flights.stats import outcome_rates

    n, seed = 8, 3
    env = UrbanFlowVectorEnv(n, LAYOUTS, "default")
    res = run_episodes(env, make_baseline("straight", env), 60, seed=seed)
    table = res.table
    want = [min(int(K.uniform(K.seed_to_u64(seed + j), k, K.D_LAYOUT) * 3), 2)
            for j, k in zip(table["sub_env"], table["env_episode"], strict=True)]
    np.testing.assert_array_equal(table["layout"], want)
    s = res.summary
    assert res.meta["layouts"] == ["paper", "tall", "far"]
    assert sum(v["episodes"] for v in s["by_layout"].values()) == s["episodes"] == 60
    for k, name in enumerate(res.meta["layouts"]):
        rates = outcome_rates(table["outcome"][table["layout"] == k])
        assert s["by_layout"][name]["rates"]["success"] == rates["success"].as_dict()
    assert s["rates"] == {o: r.as_dict() for o, r in outcome_rates(table["outcome"]).items()}
    one = run_episodes(UrbanFlowVectorEnv(n, A, "default"),
                       make_baseline("straight", env), 10, seed=seed)
    assert "layouts" not in one.meta and "by_layout" not in one.summary


def test_family_layouts_fly_each_layouts_record_and_areas_under_its_id():
    from dataclasses import dataclass

    from uavflow.envs.layouts import family_layouts

    @dataclass
    class FamilyLayout:  # what uavflow.flow.family.Layout offers the envs
        id: str
        start_area: tuple
        target_area: tuple
        flows: dict

        def open(self, record: str = "train"):
            return self.flows[record]

    fam = [FamilyLayout("L000", ((-1.8, -1.0), (0.2, 1.0)), ((2.2, 3.8), (0.2, 1.0)),
                        {"train": A, "heldout": B}),
           FamilyLayout("L001", C_START, C_TARGET, {"train": C, "heldout": C})]
    env = UrbanFlowVectorEnv(2, family_layouts(fam, "heldout"), "default")
    assert env.layout_names == ("L000", "L001")
    assert env.core.flows[0] is B and env.core.flows[1] is C
    np.testing.assert_array_equal(env.core.areas[1], [*C_START[0], *C_START[1],
                                                      *C_TARGET[0], *C_TARGET[1]])
