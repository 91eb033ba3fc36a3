"""The reference's guesses and solver, a pilot's flights as a guess, and the reference of an
evaluation (library summary, ``uavflow eval --reference``, ``uavflow plot --reference``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import uavflow.reference.episodes as R
from tests.cli_helpers import run_cli
from tests.test_reference_level_set import _still_air
from tests.tiny_run import flow_file
from uavflow.envs import kernel as K
from uavflow.envs.config import EnvConfig
from uavflow.envs.core import EnvCore
from uavflow.envs.testing import paper_geometry_flow
from uavflow.evaluate import evaluate_baseline, write_result
from uavflow.flow.dataset import open_flow
from uavflow.reference.level_set import forbidden_distance, optimal_paths
from uavflow.reference.trajopt import Episodes, Solver, replay, track_paths, upper_bounds

QUICK = Solver(iterations=4)


def test_level_set_path_bends_round_the_corner_at_the_vehicle_speed():
    flow = _still_air(0.05, [[4.0, 6.0, 0.0, 3.0]], (8.0, 5.0))
    step = 0.05
    T, paths = optimal_paths(flow, np.array([[2.0, 1.0]]), np.array([[5.0, 4.0]]), 1.0, 10.0,
                             step=step)
    p = paths[0][np.isfinite(paths[0, :, 0])]
    exact = np.hypot(2.0, 2.0) + np.hypot(1.0, 1.0)
    assert abs(T[0] - exact) / exact < 0.01
    assert np.allclose(p[0], [2.0, 1.0])
    assert np.hypot(*(p[-1] - [5.0, 4.0])) < 1e-9  # ends at the (point) target
    # It hugs the corner (4, 3), stays out of the building and flies at the speed 1.
    assert np.min(np.hypot(p[:, 0] - 4.0, p[:, 1] - 3.0)) < 0.1
    inside = (p[:, 0] > 4.0 + 0.05) & (p[:, 0] < 6.0) & (p[:, 1] < 3.0 - 0.05)
    assert not inside.any()
    seg = np.hypot(*np.diff(p[:-1], axis=0).T)
    assert np.median(seg) == pytest.approx(step, rel=0.03)
    length = np.sum(np.hypot(*np.diff(p, axis=0).T))
    assert abs(length - exact) / exact < 0.02
    psi = forbidden_distance(flow)
    assert psi.min() < 0  # (the building is there)


def test_level_set_path_in_a_uniform_current_is_straight():
    from uavflow.flow.analytic import uniform_flow
    from uavflow.flow.dataset import FlowField

    # The reachable set is the disc of radius t about a + u t: the optimal path is the
    # straight line to the first point of the target circle that this disc touches.
    flow = FlowField.from_dataset(uniform_flow(0.5, 0.2, size=(12.0, 12.0), n=(81, 81)))
    a, b, u, r = np.array([[2.0, 3.0]]), np.array([[8.0, 6.0]]), np.array([0.5, 0.2]), 0.3
    T, paths = optimal_paths(flow, a, b, 1.0, 20.0, step=0.1, radius=r)
    p = paths[0][np.isfinite(paths[0, :, 0])]
    c = a[0] + u * T[0]
    entry = b[0] + r * (c - b[0]) / np.hypot(*(c - b[0]))
    assert np.hypot(*(p[-1] - entry)) < 0.03
    d = (entry - a[0]) / np.hypot(*(entry - a[0]))
    off = (p - a[0]) @ np.array([-d[1], d[0]])  # distance off the line start -> entry
    assert np.max(np.abs(off)) < 0.03, off


def _still_episode(cfg: EnvConfig, flow) -> Episodes:
    core = EnvCore(1, flow, cfg)
    core.reset(np.ones(1, bool), [0])
    f = core.start_facts()
    return Episodes(f["start"], f["target"], core.fs[:, K.F_TH].copy(), f["start_frame"])


def test_tracked_path_reaches_the_target_through_the_env():
    flow = paper_geometry_flow("still", buildings=False, frames=2)
    cfg = EnvConfig.preset("default", max_steps=80, speed_cap=1.0, heading_range=(0.3, 0.3),
                           start_area={"x": (-1.5, -1.5), "y": (1.5, 1.5)},
                           target_area={"x": (1.5, 1.5), "y": (1.5, 1.5)})
    ep = _still_episode(cfg, flow)
    step = 0.05
    # The straight line at 0.8 h/U per unit time, from the start to the target.
    n = int(np.ceil(3.0 / (0.8 * step)))
    line = ep.start[0] + np.linspace(0, 1, n + 1)[:, None] * (ep.target[0] - ep.start[0])
    controls = track_paths(flow, cfg, ep, line[None], step)
    rep = replay(flow, cfg, ep, controls)
    assert rep["outcome"][0] == K.SUCCESS
    # Neither a hover (no path) nor the wrong way: a path away from the target fails.
    away = ep.start[0] - np.linspace(0, 1, n + 1)[:, None] * (ep.target[0] - ep.start[0])
    rep = replay(flow, cfg, ep, track_paths(flow, cfg, ep, away[None], step))
    assert rep["outcome"][0] != K.SUCCESS


@pytest.fixture(scope="module")
def planner_eval(tmp_path_factory):
    """A planner evaluation of 4 episodes on a small record, written to disk, and a cache
    folder that the tests share (each reference is computed once)."""
    d = tmp_path_factory.mktemp("ref")
    path = flow_file(d, kind="waves", u0=1.0, amplitude=0.4, frames=24)
    flow = open_flow(path)
    cfg = EnvConfig.preset("default")
    res = evaluate_baseline("planner", flow, cfg, episodes=4, seed=0, num_envs=4)
    return d / "reference", path, flow, cfg, res, write_result(res, d / "eval")["json"]


def test_a_successful_guess_counts_as_flown(planner_eval):
    _, _, flow, cfg, res, _ = planner_eval
    ep = Episodes.from_table(res.table)
    won = res.table["outcome"] == "success"
    assert won.any()
    out = upper_bounds(flow, cfg, ep, [res.trajectories["action"]], Solver(iterations=0))
    assert np.all(np.isfinite(out["t_upper"][won]))
    assert np.all(out["steps_upper"][won] <= res.table["steps"][won])


def test_pilot_guess_and_summary(planner_eval, tmp_path, monkeypatch):
    cache, _, flow, cfg, res, json_path = planner_eval
    ep = Episodes.from_table(res.table)
    kw = {"flow_sha256": res.meta["flow"]["sha256"], "cache": cache, "solver": QUICK}
    files = set(cache.glob("*.npz"))
    base = R.reference(flow, cfg, 0, 4, 4, ep, **kw)
    assert set(np.unique(base["guess"])) <= {-1, 0, 1, 2}
    # A pilot that flies the planner's flights shifted by one step: one more guess.
    actions = np.roll(np.nan_to_num(res.trajectories["action"]), 1, axis=1)
    mine = R.with_pilot(base, flow, cfg, ep, actions, **kw)
    assert np.all(mine["t_upper"] <= base["t_upper"])
    assert np.all((mine["guess"] == len(R.GUESSES)) == (mine["t_upper"] < base["t_upper"]))
    assert len(set(cache.glob("*.npz")) - files) == 2
    R.with_pilot(base, flow, cfg, ep, actions * 0.5, **kw)  # other actions, another key
    assert len(set(cache.glob("*.npz")) - files) == 3

    monkeypatch.setattr(R, "SOLVER", QUICK)
    s = R.reference_summary(res, cache=cache)  # the base reference from the cache
    again = R.reference_summary(json_path, cache=cache)  # from the files: the same episodes
    assert json.loads(json.dumps(s)) == json.loads(json.dumps(again))
    won = res.table["outcome"] == "success"
    assert sum(s["classes"].values()) == 4
    assert sum(s["failures_by_class"].values()) == int((~won).sum())
    assert s["classes"]["feasible"] >= won.sum()
    assert s["t_rl_over_t_upper"]["n"] == int(won.sum())
    assert s["t_rl_over_t_upper"]["median"] >= 1.0  # its own flights were a guess
    assert s["guesses"] == [*R.GUESSES, "pilot"]
    assert s["solver"]["iterations"] == QUICK.iterations
    assert s["pilot_free"]["reference_classes"]["feasible"] <= s["classes"]["feasible"]
    assert s["pilot_free"]["reference_classes"] == {
        c: int(np.sum(base["class"] == c)) for c in R.CLASSES}


def test_cli_eval_and_plot_with_the_reference(planner_eval, tmp_path, monkeypatch, capsys):
    cache, path, *_ = planner_eval
    monkeypatch.setenv("UAVFLOW_CACHE_DIR", str(cache.parent))  # <cache dir>/reference
    monkeypatch.setattr(R, "SOLVER", QUICK)
    code, out, err = run_cli(monkeypatch, capsys, "eval", "--policy", "straight", "--flow",
                             path, "-n", 4, "--envs", 4, "--out", tmp_path, "--reference",
                             "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert sum(doc["reference"]["classes"].values()) == 4
    assert doc["reference"]["guesses"] == list(R.GUESSES)  # a baseline is a guess already
    code, out, err = run_cli(monkeypatch, capsys, "eval", "--policy", "straight", "--flow",
                             path, "-n", 4, "--envs", 4, "--out", tmp_path, "--reference")
    assert code == 0, err
    assert "failures by class" in out and "T_RL / T_upper" in out
    code, out, err = run_cli(monkeypatch, capsys, "plot", doc["paths"]["json"], "--reference",
                             "--no-animate")
    assert code == 0, err
    for name in ("reference_paths.png", "reference_ratio.png", "reference_failures.png"):
        assert name in out
        assert (tmp_path / f"{doc['name']}-plots" / name).stat().st_size > 5000
