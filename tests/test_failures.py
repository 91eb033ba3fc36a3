"""The failure analysis of a test (where episodes fail, how) and its figure."""

from __future__ import annotations

import numpy as np
import pytest

from uavflow.envs.testing import paper_geometry_flow
from uavflow.errors import UavflowError
from uavflow.evaluate.failures import (
    exit_edges,
    failure_analysis,
    failure_row,
    nearest_building,
    pool_trajectories,
)
from uavflow.sweeps.report import first_reach, late_drop


@pytest.fixture(scope="module")
def flow():
    return paper_geometry_flow(frames=2)


def _traj(ends, outcomes, targets, steps=4):
    """Straight paths from (-1.5, 0.5) to each end, ``steps`` long, padded to 6 points."""
    ends = np.asarray(ends, float)
    e = len(ends)
    s = np.linspace(0, 1, steps + 1)[None, :, None]
    pos = np.full((e, 7, 2), np.nan)
    pos[:, : steps + 1] = np.array([-1.5, 0.5]) + s * (ends[:, None] - np.array([-1.5, 0.5]))
    return {"position": pos, "length": np.full(e, steps), "outcome": np.asarray(outcomes),
            "target": np.asarray(targets, float), "start_frame": np.zeros(e, int)}


def test_exit_edges_and_buildings(flow):
    xmin, xmax, ymin, ymax = flow.bounds
    ends = np.array([[0.0, ymin - 0.05], [0.0, ymax + 0.1], [xmin - 0.2, 1.0],
                     [xmax + 0.01, 1.0], [xmax + 0.3, ymin - 0.1]])
    assert exit_edges(ends, flow.bounds).tolist() == ["ground", "top", "upstream",
                                                      "downstream", "downstream"]
    boxes = flow.obstacles[np.argsort(flow.obstacles[:, 0])]
    beside_each = np.array([[b[0] - 0.01, (b[2] + b[3]) / 2] for b in boxes])
    assert nearest_building(beside_each, flow).tolist() == list(range(1, len(boxes) + 1))


def test_failure_analysis_counts_every_failure_once(flow):
    xmin, xmax, ymin, ymax = flow.bounds
    box2 = flow.obstacles[np.argsort(flow.obstacles[:, 0])][1]
    ends = [[3.0, 0.5], [3.0, ymin - 0.02], [xmax + 0.02, 1.2], [box2[0] - 0.01, 0.2],
            [3.0 + 0.2 + 0.5, 0.5], [3.0, 0.55]]
    outcomes = ["success", "out_of_bounds", "out_of_bounds", "crash", "timeout", "success"]
    targets = [[3.0, 0.5], [2.4, 0.3], [3.6, 0.9], [2.4, 0.9], [3.0, 0.5], [3.6, 0.3]]
    a = failure_analysis(_traj(ends, outcomes, targets), flow, target_radius=0.2,
                         bins=(2, 2))
    assert a["episodes"] == 6 and a["failures"] == 4
    assert a["outcomes"] == {"crash": 1, "out_of_bounds": 2, "timeout": 1}
    assert a["edges"] == {"ground": 1, "top": 0, "upstream": 0, "downstream": 1}
    assert a["buildings"] == {"1": 0, "2": 1}
    assert a["timeout"]["median_distance"] == pytest.approx(0.5)
    assert a["timeout"]["near"] == 0  # 0.5 h left > 2 radii
    by = a["by_target"]
    assert np.sum(by["episodes"]) == 6 and np.sum(by["failures"]) == 4
    assert by["x_edges"] == pytest.approx([2.4, 3.0, 3.6])
    # rows are y bins, then x: the timeout's and the two successes' targets share a bin
    assert by["episodes"] == [[1, 3], [1, 1]] and by["failures"] == [[1, 1], [1, 1]]
    row = failure_row("PPO", a)
    assert row.startswith("| PPO | 6 | 4 (66.7 %) | 1 (16.7 %): #2 1 | 2 (33.3 %): ground 1, "
                          "downstream 1 | 1: median 0.50 h left, 0 within 2 R |")


def test_pooled_tests_add_up(flow):
    a = _traj([[3.0, 0.5]], ["success"], [[3.0, 0.5]], steps=2)
    b = _traj([[3.0, -0.1], [2.0, 3.2]], ["out_of_bounds", "out_of_bounds"],
              [[2.5, 0.5], [3.5, 0.5]], steps=5)
    pooled = pool_trajectories([a, b])
    assert pooled["position"].shape == (3, 7, 2) and pooled["length"].tolist() == [2, 5, 5]
    got = failure_analysis(pooled, flow, 0.2)
    assert got["failures"] == 2 and got["edges"]["ground"] == 1 and got["edges"]["top"] == 1


def test_late_drop_is_best_minus_last_moving_average():
    assert late_drop([0.1, 0.2]) is None
    rising = [0.1 * k for k in range(10)]
    assert late_drop(rising) == pytest.approx(0.0)
    peak = [0.5] * 5 + [0.9] * 5 + [0.4] * 5
    assert late_drop(peak) == pytest.approx(0.9 - 0.4)


def test_first_reach_is_the_first_evaluation_at_or_above_the_level():
    from uavflow.sweeps.report.tables import reach_text

    curve = [(100, 0.5), (200, 0.95), (300, 0.85), (400, 0.9)]
    assert first_reach(curve) == 200
    assert first_reach(curve, 0.99) is None
    assert first_reach([(5, 0.9)]) == 5  # the level itself counts
    # the plan's baseline (paper_task_tuned, 5 seeds): median 13.3M, range 6.8-15.8M
    assert reach_text([15_769_600, 6_835_200, 13_491_200, 13_260_800, 12_697_600]) == \
        "13.3M (6.8M-15.8M)"
    # a seed that never got there ranks beyond all others and is listed
    assert reach_text([4_000_000, None, 2_000_000]) == "4.0M (2.0M-4.0M; 1 not reached)"
    assert reach_text([None, None, 1_000_000]) == "not reached (1.0M; 2 not reached)"
    assert reach_text([None]) == "not reached"
    assert reach_text([1_000_000, 3_000_000]) == "2.0M (1.0M-3.0M)"


def test_failure_figure(flow, tmp_path):
    from uavflow.plots.failures import render_failures

    t = _traj([[3.0, -0.1], [3.0, 0.5], [4.3, 1.0]], ["out_of_bounds", "success",
                                                      "out_of_bounds"],
              [[2.5, 0.5], [3.0, 0.5], [3.5, 0.9]])
    path = render_failures(flow, [("PPO", t, failure_analysis(t, flow, 0.2))] * 2,
                           tmp_path / "failures.png")
    assert path.stat().st_size > 5000


def test_cell_curves_average_seeds_and_band_them(tmp_path):
    from uavflow.plots.training import _moving_mean, render_cell_curves

    np.testing.assert_allclose(_moving_mean(np.array([1.0, 3.0, 5.0, 7.0]), 2),
                               [1.0, 2.0, 4.0, 6.0])
    steps = np.arange(1, 11) * 1000.0

    def metrics(sr):
        return {"env_steps": steps, "eval_success_rate": np.where(np.arange(10) % 2, sr, np.nan)}

    cells = [("PPO", "ppo", [metrics(0.5), metrics(0.7)]), ("none yet", "td3", [])]
    path = render_cell_curves(cells, tmp_path / "cells.png")
    assert path.stat().st_size > 5000
    with pytest.raises(UavflowError, match="no training-time evaluations"):
        render_cell_curves([("x", "ppo", [metrics(np.nan)])], tmp_path / "none.png")
