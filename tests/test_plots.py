"""Figures of runs and evaluations, rendered with Agg from tiny real runs."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from PIL import Image

from tests.tiny_run import flow_file, make_tiny_run
from uavflow.evaluate.report import compare_runs, plot_run, unpaired
from uavflow.flow.dataset import open_flow
from uavflow.plots.training import ema, read_metrics
from uavflow.plots.trajectories import frame_at, pick_episodes


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("plotruns")
    flow = flow_file(d, kind="waves")
    return make_tiny_run(d, flow, "ppo-lstm"), make_tiny_run(d, flow, "ppo")


def assert_real_png(path, min_size=(600, 300)):
    with Image.open(path) as im:
        assert im.format == "PNG"
        assert im.size[0] >= min_size[0] and im.size[1] >= min_size[1]
        px = np.asarray(im.convert("RGB"), dtype=np.float64)
    assert px.std() > 20  # not a blank canvas
    assert len(np.unique(px.reshape(-1, 3), axis=0)) > 200  # lines, text and a colour map


def test_plot_run_writes_every_figure(runs):
    run = runs[0]
    written = plot_run(run, episodes=10, max_trajectories=10)
    names = {w.path.name for w in written}
    assert names == {"learning_curve.png", "trajectories.png", "trajectories_panels.png",
                     "episode.gif", "mu_sigma.png"}
    for w in written:
        assert w.path.parent == run / "plots"
        if w.path.suffix == ".png":
            assert_real_png(w.path)
    with Image.open(run / "plots" / "episode.gif") as gif:
        assert gif.format == "GIF" and gif.n_frames >= 3
        gif.seek(0)
        first = np.asarray(gif.convert("RGB"), dtype=np.int16)
        gif.seek(gif.n_frames - 1)
        last = np.asarray(gif.convert("RGB"), dtype=np.int16)
    assert np.abs(first - last).sum() > 0  # the UAV (and the flow) moved
    # The evaluation it drew is kept, and used again next time instead of re-evaluating.
    evals = sorted(p.name for p in (run / "eval").glob("*.json"))
    assert evals == ["best-flow-s0.json"]
    again = plot_run(run, animate=False)
    assert "evaluated now" not in " ".join(w.what for w in again)


def test_compare_overlays_runs_with_a_rate_table(runs, tmp_path):
    written, rows = compare_runs(list(runs), tmp_path, episodes=8)
    assert [r["algo"] for r in rows] == ["ppo-lstm", "ppo"]
    assert unpaired(rows) == []  # same flow, seed and sub-envs: the same episodes
    assert unpaired([rows[0], {**rows[1], "seed": 1}]) == ["seeds"]
    for r in rows:
        assert 0 <= r["success"]["low"] <= r["success"]["rate"] <= r["success"]["high"] <= 1
    assert_real_png(tmp_path / "compare.png")
    lines = (tmp_path / "compare.csv").read_text().splitlines()
    assert lines[0].startswith("run,algo,evaluation") and len(lines) == 3


def test_cli_plot_and_compare(runs, tmp_path, monkeypatch, capsys):
    from uavflow.cli import main

    for args in (["plot", str(runs[1]), "-n", "6", "--no-animate", "--out", str(tmp_path / "p")],
                 ["compare", *map(str, runs), "-n", "6", "--out", str(tmp_path / "c")]):
        monkeypatch.setattr(sys, "argv", ["uavflow", *args])
        main()
        out = capsys.readouterr().out
        assert str(tmp_path) in out
    assert_real_png(tmp_path / "p" / "trajectories.png")
    assert not (tmp_path / "p" / "episode.gif").exists()
    assert "SR" in out and "[" in out


def test_ema_follows_the_paper_formula_and_skips_gaps():
    v = np.array([1.0, 3.0, np.nan, 3.0])
    m, s = ema(v, alpha=0.5)
    np.testing.assert_allclose(m, [1.0, 2.0, 2.0, 2.5])
    assert s[0] == 0 and s[1] > 0 and s[2] == s[1]


def test_metrics_reader_and_frame_lookup(runs):
    m = read_metrics(runs[0])
    assert m["episodes"].size == 3 and np.isfinite(m["eval_success_rate"]).all()
    flow = open_flow(runs[0].parent.parent / "flow.nc")
    assert frame_at(flow, float(flow.time[5])) == 5
    assert frame_at(flow, float(flow.time[-1]) + flow.dt) == 0  # the record wraps
    assert frame_at(flow, float(flow.time[-1]) + flow.dt, "clamp") == flow.nt - 1


def test_pick_episodes_shows_every_outcome():
    outcomes = ["crash"] * 6 + ["success", "timeout"]
    assert pick_episodes(outcomes, 4) == [0, 1, 6, 7]


@pytest.mark.parametrize("episodes,log", [((100, 200), False), ((100, 5000), True)])
def test_compare_uses_a_log_axis_for_runs_of_very_different_lengths(episodes, log, tmp_path,
                                                                     monkeypatch):
    from uavflow.plots import training

    figs = []
    monkeypatch.setattr(training, "save_figure", lambda fig, path: figs.append(fig) or path)
    specs = []
    for algo, total in zip(("td3", "ppo"), episodes, strict=True):
        n = 20
        metrics = {"episodes": np.full(n, total / n), "return_mean": np.linspace(-20, 60, n),
                   "rolling_success_rate": np.linspace(0, 1, n),
                   "rolling_crash_rate": np.zeros(n)}
        specs.append(training.CurveSpec(algo, algo, metrics))
    training.render_compare(specs, tmp_path / "c.png")
    ax_return, ax_rates = figs[0].axes[:2]
    assert ax_return.get_xscale() == ax_rates.get_xscale() == ("log" if log else "linear")
    assert ("log scale" in ax_rates.get_xlabel()) == log
