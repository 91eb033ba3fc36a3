"""Issue 28's screen rules (benchmarks/paper_best_screen.py) and the search's keep."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.bench_helpers import load_benchmark

ROOT = Path(__file__).resolve().parents[1]


screen = load_benchmark("paper_best_screen")


def _row(trial: str, val: float | None, score: float | None = 0.8, **params) -> dict:
    return {"trial": trial, "state": "completed" if val is not None else "stopped early",
            "params": {"agent.lr": 1e-3, **params}, "env_steps": 4_000_000 if val else 1_000_000,
            "score": score, "val_score": val, "error": None}


def test_r1_takes_the_best_validation_srs_over_both_parts_and_only_finished_trials():
    tables = {"tune_paper_ppo_lstm_a": [_row("ppo-lstm-ta1", 0.90), _row("ppo-lstm-ta2", None),
                                        _row("ppo-lstm-ta3", 0.95)],
              "tune_paper_ppo_lstm_b": [_row("ppo-lstm-tb1", 0.93), _row("ppo-lstm-tb2", 0.80)]}
    got = screen.candidates(tables)
    assert [r["trial"] for r in got] == ["ppo-lstm-ta3", "ppo-lstm-tb1", "ppo-lstm-ta1"]
    assert [screen.sweep_name(r) for r in got][:2] == ["paper_best_screen_a_ta3",
                                                       "paper_best_screen_b_tb1"]
    # fewer finished trials than candidates: all of them
    assert len(screen.candidates({"p_a": [_row("ppo-lstm-t1", 0.5), _row("ppo-lstm-t2", None)]})
               ) == 1


def test_r1_breaks_a_validation_tie_by_training_time_score_then_trial_id():
    tables = {"x_a": [_row("ppo-lstm-tz", 0.9, score=0.7), _row("ppo-lstm-ty", 0.9, score=0.8),
                      _row("ppo-lstm-tx", 0.9, score=0.7)]}
    assert [r["trial"] for r in screen.candidates(tables)] == ["ppo-lstm-ty", "ppo-lstm-tx",
                                                               "ppo-lstm-tz"]


def test_written_specs_are_valid_sweeps_of_the_candidates_knobs(tmp_path):
    """Each spec parses as a sweep: 3 seeds x 8M on `paper`, the trial's knobs as overrides
    (floats at full precision), and today's is lstm_decline's cell D."""
    from uavflow.agents.config import PPOLSTMConfig, _preset_values
    from uavflow.sweeps.spec import load_spec

    lr = 0.0012345678901234
    parts = {}
    for part, rows in (("tune_paper_ppo_lstm_a", [_row("ppo-lstm-ta1", 0.9, **{
            "agent.lr": lr, "agent.lstm_hidden": 32, "agent.privileged_critic": True,
            "agent.lr_schedule": "cosine"})]),
            ("tune_paper_ppo_lstm_b", [_row("ppo-lstm-tb1", 0.8)])):
        (tmp_path / part).mkdir()
        (tmp_path / part / "trials.json").write_text(json.dumps({"rows": rows}))
        parts[part] = rows
    out = tmp_path / "specs"
    written = screen.write_specs(tmp_path, out)
    names = sorted(p.name for p, _ in written)
    assert names == ["paper_best_screen_a_ta1.yaml", "paper_best_screen_b_tb1.yaml",
                     "paper_best_screen_today.yaml"]
    spec = load_spec(out / "paper_best_screen_a_ta1.yaml")
    assert spec.seeds == [0, 1, 2] and spec.steps == 8_000_000 and spec.algos == ["ppo-lstm"]
    assert spec.overrides["env.preset"] == "paper" and spec.overrides["agent.lr"] == lr
    agent = {k.removeprefix("agent."): v for k, v in spec.overrides.items() if k != "env.preset"}
    PPOLSTMConfig.model_validate({**_preset_values("ppo-lstm", "default"), **agent})
    today = load_spec(out / "paper_best_screen_today.yaml")
    decline = load_spec(ROOT / "examples" / "sweeps" / "lstm_decline.yaml")
    assert today.overrides == {"env.preset": "paper", "agent.target_kl": None,
                               "agent.chunk_len": 80}
    assert decline.grid["agent.target_kl"][0] is None and decline.grid["agent.chunk_len"][0] == 80
    assert (today.steps, today.seeds, today.training) == (decline.steps, decline.seeds,
                                                          decline.training)


def test_write_specs_refuses_without_both_parts(tmp_path):
    with pytest.raises(SystemExit, match="missing"):
        screen.write_specs(tmp_path, tmp_path / "specs")


def test_r2_chooses_the_best_mean_and_compares_it_with_today():
    got = screen.decide({"paper_best_screen_today": [0.88, 0.86, 0.87],
                         "paper_best_screen_a_t1": [0.90, 0.91, 0.86],
                         "paper_best_screen_b_t2": [0.95, 0.80, 0.81],
                         "paper_best_screen_b_t3": [0.99, None, 0.99]})
    assert got["chosen"] == "paper_best_screen_a_t1"  # t3 has an unfinished seed
    assert got["means"]["paper_best_screen_b_t3"] is None
    assert got["beats_today"] is True
    none = screen.decide({"paper_best_screen_today": [0.95, 0.95, 0.95],
                          "paper_best_screen_a_t1": [0.90, 0.91, 0.86]})
    assert none["chosen"] == "paper_best_screen_a_t1" and none["beats_today"] is False
    text = screen.markdown(none, {"paper_best_screen_today": {"agent.chunk_len": 80},
                                  "paper_best_screen_a_t1": {"agent.lr": 0.002}})
    assert "search found nothing" in text and "89.0" in text


def test_validation_srs_reads_selected_checkpoints_of_a_kept_sweep(tmp_path):
    """A kept sweep (runs/<id>/) reads as a live one; an unfinished run gives None."""
    sweep = tmp_path / "s"
    trials = [{"id": f"ppo-lstm-s{s}", "seed": s} for s in (1, 0)]
    (sweep / "runs").mkdir(parents=True)
    (sweep / "sweep.json").write_text(json.dumps({"trials": trials}))
    run = sweep / "runs" / "ppo-lstm-s0" / "checkpoints"
    run.mkdir(parents=True)
    (run / "selected.json").write_text(json.dumps({
        "selected": "step_1.pt", "candidates": [{"checkpoint": "last", "success": 0.5},
                                                {"checkpoint": "step_1.pt", "success": 0.75}]}))
    (sweep / "runs" / "ppo-lstm-s1").mkdir()
    (sweep / "runs" / "ppo-lstm-s1" / "sweep_facts.json").write_text('{"finished": false}')
    assert screen.validation_srs(sweep) == [0.75, None]


def test_keep_tune_copies_the_record_and_small_files_only(tmp_path):
    keep = load_benchmark("keep_sweep")
    tune = tmp_path / "tune_x"
    rows = [{"trial": "ppo-lstm-t1"}, {"trial": "ppo-lstm-t2"}]
    (tune / "ppo-lstm-t1" / "eval").mkdir(parents=True)
    (tune / "ppo-lstm-t1" / "checkpoints").mkdir()
    (tune / "tune").mkdir()
    for name in ("tune.json", "trials.md", "trials.csv", "best_config.json"):
        (tune / name).write_text("{}")
    (tune / "trials.json").write_text(json.dumps({"rows": rows}))
    (tune / "ppo-lstm-t1" / "metrics.csv").write_text("a\n")
    (tune / "ppo-lstm-t1" / "eval" / "validation.json").write_text("{}")
    (tune / "ppo-lstm-t1" / "checkpoints" / "last.pt").write_bytes(b"x" * 1000)
    (tune / "tune" / "state.json").write_text("{}")
    dest = tmp_path / "kept"
    size = keep.keep_tune(tune, dest)
    files = sorted(str(p.relative_to(dest)) for p in dest.rglob("*") if p.is_file())
    assert files == ["best_config.json", "runs/ppo-lstm-t1/eval/validation.json",
                     "runs/ppo-lstm-t1/metrics.csv", "trials.csv", "trials.json", "trials.md",
                     "tune.json"]
    assert size == sum((dest / f).stat().st_size for f in files)


def test_confirmation_split_fits_each_sweep_in_a_session():
    # 7,000 steps/s: 30M in 1.19 h, two rounds of two per 2.5 h session
    assert screen.confirmation_split(7000) == [[0, 1, 2, 3], [4]]
    # 25,000 steps/s: 0.33 h, all five in one sweep
    assert screen.confirmation_split(25000) == [[0, 1, 2, 3, 4]]
    # 3,000 steps/s: 2.8 h, longer than a session: one round of two per sweep
    assert screen.confirmation_split(3000) == [[0, 1], [2, 3], [4]]


def test_decide_end_to_end_on_kept_screen_sweeps(tmp_path, monkeypatch):
    """From the written specs and kept screen sweeps to screen.md/json: the chosen sweep, its
    agent keys, its measured speed and the confirmation's split."""
    results, specs, sweeps = tmp_path / "results", tmp_path / "specs", tmp_path / "sweeps"
    for part in screen.PARTS:
        (results / part).mkdir(parents=True)
        (results / part / "trials.json").write_text(json.dumps({"rows": [
            _row(f"ppo-lstm-t{part[-1]}1", 0.9, **{"agent.lstm_hidden": 64})]}))
    monkeypatch.setattr(screen, "SPECS", specs)
    written = [p.stem for p, _ in screen.write_specs(results, specs)]
    srs = {"paper_best_screen_today": 0.85, "paper_best_screen_a_ta1": 0.97,
           "paper_best_screen_b_tb1": 0.93}
    for name in written:
        trials = [{"id": f"ppo-lstm-s{s}", "seed": s} for s in screen.SEEDS]
        (sweeps / name).mkdir(parents=True)
        (sweeps / name / "sweep.json").write_text(json.dumps({"trials": trials}))
        for t in trials:
            run = sweeps / name / "runs" / t["id"]
            (run / "checkpoints").mkdir(parents=True)
            (run / "checkpoints" / "selected.json").write_text(json.dumps({
                "selected": "last", "candidates": [{"checkpoint": "last",
                                                    "success": srs[name]}]}))
            (run / "timing.csv").write_text("iteration,env_steps,seconds,steps_per_s\n"
                                            "1,1,60,10\n2,2,1,7000\n3,3,1,7000\n")
    result = screen.run_decide(sweeps, results)
    assert result["chosen"] == "paper_best_screen_a_ta1" and result["beats_today"]
    assert result["agent"] == {"lr": 1e-3, "lstm_hidden": 64}
    assert result["steps_per_s"] == 7000 and result["confirmation_split"] == [[0, 1, 2, 3], [4]]
    text = (results / "screen.md").read_text()
    assert "paper_best_screen_a_ta1 **chosen**" in text and "[0, 1, 2, 3] and [4]" in text
    assert json.loads((results / "screen.json").read_text())["chosen"] == result["chosen"]


def test_confirm_writes_the_split_as_paper_best_sweeps_and_refuses_a_stale_preset(
        tmp_path, monkeypatch):
    """Stage 3's specs follow screen.json's split; they are written only while the
    `paper-best` preset is the default preset plus the screen's chosen agent keys."""
    import uavflow.agents.config as config
    from uavflow.sweeps.spec import load_spec

    chosen = {"lr": 2e-3, "lstm_hidden": 64, "separate_value": True}
    (tmp_path / "screen.json").write_text(json.dumps({
        "chosen": "paper_best_screen_a_ta1", "agent": chosen, "steps_per_s": 7000.0,
        "confirmation_split": [[0, 1, 2, 3], [4]]}))
    real = config._preset_values
    preset = {**real("ppo-lstm", "default"), **chosen}

    def fake(algo, name):
        return dict(preset) if name == "paper-best" else real(algo, name)

    monkeypatch.setattr(config, "_preset_values", fake)
    out = tmp_path / "specs"
    out.mkdir()
    written = screen.write_confirm(tmp_path, out)
    assert [p.stem for p in written] == ["paper_best_confirm_a", "paper_best_confirm_b"]
    a, b = (load_spec(p) for p in written)
    assert (a.seeds, b.seeds) == ([0, 1, 2, 3], [4])
    assert a.steps == 30_000_000 and a.algos == ["ppo-lstm"]
    assert a.overrides == {"preset": "paper-best", "env.preset": "paper"}
    tuned = load_spec(ROOT / "examples" / "sweeps" / "paper_task_tuned_ppo_lstm_a.yaml")
    assert (a.training, a.steps, a.flows) == (tuned.training, tuned.steps, tuned.flows)
    assert "paper_best_confirm_a paper_best_confirm_b" in written[0].read_text()

    preset["lr"] = 1e-3  # the preset no longer is the choice
    with pytest.raises(SystemExit, match=r"differs .* at \['lr'\]"):
        screen.write_confirm(tmp_path, out)
    (tmp_path / "screen.json").write_text(json.dumps({"chosen": None, "agent": None}))
    with pytest.raises(SystemExit, match="chose nothing"):
        screen.write_confirm(tmp_path, out)


def test_paper_best_preset_is_the_screens_choice(tmp_path):
    """The `paper-best` agent preset is the `default` preset plus the agent keys rule R2
    chose (committed screen.json): a change to either fails here. PPO+LSTM's only, in one
    line from the installed script for the other agents."""
    import subprocess
    import sys

    from uavflow.agents.config import PPOLSTMConfig, _preset_values, agent_preset
    from uavflow.errors import ConfigError

    chosen = json.loads((screen.RESULTS / "screen.json").read_text())
    assert chosen["agent"], "the screen chose nothing"
    want = {**_preset_values("ppo-lstm", "default"), **chosen["agent"]}
    assert _preset_values("ppo-lstm", "paper-best") == want
    assert agent_preset("ppo-lstm", "paper-best") == PPOLSTMConfig.model_validate(want)
    for algo in ("ppo", "td3"):
        with pytest.raises(ConfigError, match="paper-best is for ppo-lstm only"):
            agent_preset(algo, "paper-best")
    uavflow = Path(sys.executable).parent / "uavflow"
    r = subprocess.run([str(uavflow), "train", "--algo", "td3", "--agent-preset", "paper-best",
                        "--runs-dir", str(tmp_path / "runs")], capture_output=True, text=True,
                       timeout=300)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "paper-best is for ppo-lstm only" in lines[0]
    assert not (tmp_path / "runs").exists()


def test_the_committed_confirmation_specs_are_confirm_s_output(tmp_path):
    """examples/sweeps/paper_best_confirm_*.yaml are what `confirm` writes from the committed
    screen.json, and together they fly seeds 0-4 once each with the paper-best preset."""
    from uavflow.sweeps import load_spec
    from uavflow.sweeps.spec import expand_trials

    written = screen.write_confirm(screen.RESULTS, tmp_path)
    committed = sorted(screen.SPECS.glob(f"{screen.CONFIRM}_*.yaml"))
    assert [p.name for p in committed] == [p.name for p in written]
    for mine, theirs in zip(written, committed, strict=True):
        assert mine.read_text() == theirs.read_text()
    trials = [t for p in committed for t in expand_trials(load_spec(p), ["builtin"])]
    assert sorted(t.seed for t in trials) == list(range(screen.CONFIRM_SEEDS))
    assert all(t.run_spec["preset"] == "paper-best" and t.run_spec["env"]["preset"] == "paper"
               and t.run_spec["training"]["total_steps"] == 30_000_000 for t in trials)
