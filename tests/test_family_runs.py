"""Runs on a city family (issue 31 part 3): ``uavflow train``, ``select``, ``eval`` and
``sweep`` take a family manifest as ``--flow``; training flies the train layouts,
training-time evaluation and checkpoint selection the validation layouts, and the test the
test layouts, which neither saw. Each through the installed console script where a user
touches it, on a family small enough to simulate in seconds."""

from __future__ import annotations

import functools
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

from tests.cli_helpers import run_cli
from tests.tiny_run import flow_file, make_tiny_run
from uavflow.envs.layouts import FamilyFlow
from uavflow.flow.family import FamilySpec, generate_family

UAVFLOW = Path(sys.executable).parent / "uavflow"
SRC = Path(__file__).resolve().parents[1] / "src"

#: One train, one validation and one test layout (plus the paper's, always a test layout),
#: 8 cells per h, six frames per record: episodes of four steps fit.
SPEC = FamilySpec(count=3, seed=3, splits=(1, 1, 1), resolution=8, output_resolution=8,
                  spinup=0.5, train_frames=6, heldout_frames=6)
SHORT = ["--set", "env.max_steps=4", "--set", "eval_env.max_steps=4"]
TINY = ["--set", "agent.num_envs=8", "--set", "agent.rollout_steps=40", "--set",
        "agent.minibatch_size=160", "--set", "training.eval_every=1", "--set",
        "training.eval_episodes=8", "--set", "training.eval_envs=8", "--set",
        "training.checkpoint_every=1", *SHORT]


def uavflow(*args: object, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """The installed console script on this checkout's code, stdout and stderr piped."""
    assert UAVFLOW.is_file(), f"{UAVFLOW} missing: pip install -e . first"
    path = os.pathsep.join(p for p in (str(SRC), os.environ.get("PYTHONPATH")) if p)
    env = {**os.environ, "PYTHONPATH": path, "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    return subprocess.run([str(UAVFLOW), *map(str, args)], capture_output=True, text=True,
                          timeout=600, env=env, cwd=cwd)


def one_line_error(r: subprocess.CompletedProcess[str] | tuple[int, str, str], *phrases: str
                   ) -> None:
    """Exit status 2 and one ``error:`` line holding every phrase (of a console-script
    process, or of :func:`run_cli`'s in-process call, which is cheaper)."""
    code, out, err = (r.returncode, r.stdout, r.stderr) if not isinstance(r, tuple) else r
    assert code == 2, (code, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for phrase in phrases:
        assert phrase in lines[0], (phrase, lines[0])


@pytest.fixture(scope="module")
def family(tmp_path_factory) -> Path:
    return generate_family(SPEC, tmp_path_factory.mktemp("family"), workers=1, progress=False)


@pytest.fixture(scope="module")
def family_run(family, tmp_path_factory) -> Path:
    """A PPO run trained for two iterations on the family, by the console script."""
    root = tmp_path_factory.mktemp("runs")
    r = uavflow("train", "--algo", "ppo", "--flow", family, "--steps", 640, *TINY,
                "--runs-dir", root)
    assert r.returncode == 0, r.stderr
    return Path(r.stdout.strip())


def _ids(manifest: Path, split: str) -> list[str]:
    doc = json.loads(manifest.read_text())
    return [lay["id"] for lay in doc["layouts"] if lay["split"] == split]


def test_the_splits(family):
    assert (_ids(family, "train"), _ids(family, "val"), _ids(family, "test")) == (
        ["L000"], ["L001"], ["L002", "paper"])


def test_a_run_freezes_train_and_validation_layouts(family, family_run):
    config = json.loads((family_run / "config.json").read_text())
    flow, ev = config["flow"], config["eval_flow"]
    assert flow["family"] == ev["family"] == str(family.resolve())
    assert (flow["split"], flow["record"], list(flow["content"])) == ("train", "train", ["L000"])
    assert (ev["split"], ev["record"], list(ev["content"])) == ("val", "heldout", ["L001"])
    assert flow["family_key"] == ev["family_key"] == FamilyFlow(family).family_key
    # the speed caps are frozen from the training layouts, as for a single record
    assert config["env"]["flow_speed"] == pytest.approx(FamilyFlow(family).v_ref)


def test_a_family_run_resumes_bit_for_bit(family, family_run, tmp_path):
    """Stopped after one iteration and resumed to two, the run's metrics are the
    uninterrupted run's (the family's splits reopened from the frozen config)."""
    r = uavflow("train", "--algo", "ppo", "--flow", family, "--steps", 320, *TINY,
                "--runs-dir", tmp_path)
    assert r.returncode == 0, r.stderr
    run = Path(r.stdout.strip())
    r = uavflow("train", "--resume", run, "--steps", 640)
    assert r.returncode == 0, r.stderr
    assert (run / "metrics.csv").read_text() == (family_run / "metrics.csv").read_text()


def test_selection_validates_on_the_validation_layouts(family_run, monkeypatch):
    import uavflow.evaluate.selection as selection

    flown = []
    real = selection.evaluate_run

    def spy(*args, **kwargs):
        result = real(*args, **kwargs)
        flow = result.meta["flow"]
        flown.append((flow["split"], tuple(sorted(flow["layouts"]))))
        return result

    monkeypatch.setattr(selection, "evaluate_run", spy)
    doc = selection.select_checkpoint(family_run, candidates=1, episodes=10)
    assert flown and set(flown) == {("val", ("L001",))}
    assert (family_run / "checkpoints" / "selected.pt").is_file() and doc["selected"]


def test_eval_tests_on_the_unseen_layouts_per_layout_and_pooled(family_run):
    r = uavflow("eval", family_run, "-c", "last", "-n", 40, "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    flow = doc["flow"]
    assert (flow["split"], flow["record"], sorted(flow["layouts"])) == (
        "test", "heldout", ["L002", "paper"])
    by = doc["summary"]["by_layout"]
    assert sorted(by) == ["L002", "paper"]
    assert sum(row["episodes"] for row in by.values()) == 40
    assert all(row["episodes"] > 0 for row in by.values())
    for outcome in ("success", "crash"):
        pooled = doc["summary"]["rates"][outcome]
        assert pooled["k"] == sum(row["rates"][outcome]["k"] for row in by.values())
    assert doc["name"] == "last-urban-family-test-s0"
    from uavflow.evaluate.evaluation import flew_own_record

    assert flew_own_record(doc)
    # the episodes' layouts are the test ones, drawn per episode
    rows = (family_run / "eval" / doc["files"]["episodes"]).read_text().splitlines()
    column = rows[0].split(",").index("layout")
    assert {int(line.split(",")[column]) for line in rows[1:]} == {0, 1}


def test_eval_of_another_split_is_named_apart_and_not_the_test(family_run):
    r = uavflow("eval", family_run, "-c", "last", "-n", 10, "--split", "val")
    assert r.returncode == 0, r.stderr
    assert "family urban-family, val layouts" in r.stdout
    doc = json.loads((family_run / "eval" / "last-urban-family-val-s0.json").read_text())
    assert list(doc["flow"]["layouts"]) == ["L001"] and "by_layout" not in doc["summary"]
    from uavflow.evaluate.evaluation import flew_own_record

    assert not flew_own_record(doc)


def test_plot_draws_a_panel_per_layout_and_the_rates(family_run, tmp_path):
    r = uavflow("eval", family_run, "-c", "last", "-n", 30, "--name", "forplot")
    assert r.returncode == 0, r.stderr
    out = tmp_path / "plots"
    r = uavflow("plot", family_run / "eval" / "forplot.json", "--out", out, "--no-animate")
    assert r.returncode == 0, r.stderr
    from matplotlib.image import imread

    panels, rates = imread(out / "trajectories_layouts.png"), imread(out / "layout_rates.png")
    assert panels.shape[1] > 1.5 * panels.shape[0]  # two panels side by side
    assert rates.shape[0] > 200 and rates.std() > 0.05
    # each layout's trajectories in the result, indexed as the per-layout rates are
    from uavflow.evaluate import load_result, load_trajectories

    doc = load_result(family_run / "eval" / "forplot.json")
    layout = load_trajectories(family_run / "eval" / "forplot.json")["layout"]
    counts = {name: int((layout == k).sum()) for k, name in enumerate(doc["layouts"])}
    assert counts == {k: v["episodes"] for k, v in doc["summary"]["by_layout"].items()}


def test_a_single_layout_run_flies_the_family_test_layouts(family, tmp_path, monkeypatch,
                                                           capsys):
    """The generalisation gap's measurement: a policy trained on one record, flown on the
    family's unseen layouts."""
    run = make_tiny_run(tmp_path, flow_file(tmp_path), algo="ppo", steps=320,
                        env={"max_steps": 4}, eval_env={"max_steps": 4})
    r = uavflow("eval", run, "-c", "last", "-n", 20, "--flow", family, "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["flow"]["split"] == "test"
    assert sorted(doc["summary"]["by_layout"]) == ["L002", "paper"]
    from uavflow.evaluate.evaluation import flew_own_record

    assert not flew_own_record(doc)
    cli = functools.partial(run_cli, monkeypatch, capsys)
    one_line_error(cli("eval", run, "-c", "last", "-n", 4, "--split", "test"),
                   "was not trained on a city family")
    one_line_error(cli("eval", run, "-c", "last", "-n", 4, "--split", "test", "--flow",
                       flow_file(tmp_path)), "applies to a city family")


def test_a_changed_or_missing_family_is_one_line(family, family_run, tmp_path, monkeypatch,
                                                 capsys):
    uavflow = functools.partial(run_cli, monkeypatch, capsys)  # in-process: cheaper
    run = tmp_path / family_run.name
    shutil.copytree(family_run, run)
    config = json.loads((run / "config.json").read_text())
    config["eval_flow"]["content"]["L001"] = "0" * 16
    (run / "config.json").write_text(json.dumps(config))
    one_line_error(uavflow("eval", run, "-c", "last", "-n", 4),
                   "changed since the run started", "L001")
    config["eval_flow"]["content"]["L001"] = json.loads(
        (family_run / "config.json").read_text())["eval_flow"]["content"]["L001"]
    config["eval_flow"]["family_key"] = "0" * 16
    (run / "config.json").write_text(json.dumps(config))
    one_line_error(uavflow("eval", run, "-c", "last", "-n", 4),
                   "family's other layouts or records differ")
    # a test record gone: the family's manifest names it
    copy = tmp_path / "copy"
    shutil.copytree(family.parent, copy)
    doc = json.loads((copy / "family.json").read_text())
    test = next(lay for lay in doc["layouts"] if lay["id"] == "L002")
    (copy / test["records"]["heldout"]["path"]).unlink()
    one_line_error(uavflow("eval", "--policy", "straight", "--flow", copy / "family.json",
                           "-n", 4, "--set", "max_steps=4"),
                   "layout L002's heldout record", "is missing")
    one_line_error(uavflow("train", "--algo", "ppo", "--flow", tmp_path / "none.json"),
                   "family manifest", "does not exist")


def test_baselines_fly_a_family_without_a_run(family, monkeypatch, capsys):
    r = uavflow("eval", "--policy", "straight", "--flow", family, "-n", 20, "--set",
                "max_steps=4", "--json", "--out", family.parent / "baselines")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert sorted(doc["summary"]["by_layout"]) == ["L002", "paper"]
    assert doc["env"]["flow_speed"] == pytest.approx(FamilyFlow(family).v_ref)
    cli = functools.partial(run_cli, monkeypatch, capsys)  # in-process: cheaper
    one_line_error(cli("eval", "--policy", "planner", "--flow", family, "-n", 4, "--set",
                       "max_steps=4"), "plans on one layout")
    one_line_error(cli("eval", "--policy", "optimal", "--flow", family, "-n", 4,
                       "--split", "val"), "optimal reference flies one record")
    one_line_error(cli("eval", "--policy", "optimal", "--flow", family, "-n", 4, "--set",
                       "max_steps=4"), "optimal reference plans on one record")


def test_gymnasium_and_sb3_factories_take_a_manifest(family):
    """``flow=<manifest>`` flies the training layouts, through gym.make and SB3's own
    env factory alike."""
    from stable_baselines3.common.env_util import make_vec_env

    env = gym.make("uavflow/UrbanFlow-v0", flow=str(family), config={"max_steps": 4})
    assert env.unwrapped.layout_names == ("L000",)
    obs, info = env.reset(seed=1)
    assert info["layout"] == 0 and env.observation_space.contains(obs)
    vec = make_vec_env("uavflow/UrbanFlow-v0", n_envs=2,
                       env_kwargs={"flow": str(family), "config": {"max_steps": 4}})
    assert vec.reset().shape[0] == 2
    vec.close()
    held = FamilyFlow(family, "test", "heldout")
    assert [lay.name for lay in held] == ["L002", "paper"] and len(held) == 2
    assert [lay.flow.nt for lay in held] == [SPEC.heldout_frames] * 2
    assert held.v_ref == max(lay.flow.v_ref for lay in held)


def test_bad_split_or_record_is_one_line(family):
    from uavflow.errors import UavflowError

    with pytest.raises(UavflowError, match="unknown split 'dev'"):
        FamilyFlow(family, "dev")
    with pytest.raises(UavflowError, match="unknown family record 'both'"):
        FamilyFlow(family, "train", "both")


def test_a_family_reference_names_its_split(family):
    from pydantic import ValidationError

    from uavflow.runs import FlowRef

    with pytest.raises(ValidationError, match="family reference names its manifest, split"):
        FlowRef(family=str(family), content={"L000": "0" * 16})
    with pytest.raises(ValidationError, match="one of a path, a built-in record or a family"):
        FlowRef(path="a.nc", family=str(family), split="train", record="train",
                family_key="k", content={"L000": "0" * 16})


def test_a_sweep_plans_and_opens_a_family(family, tmp_path, monkeypatch, capsys):
    """A sweep spec's flow may be a manifest: every trial trains on the train layouts and
    evaluates on the validation ones, and a worker reopens them as planned."""
    from uavflow.runs.trainer import Trainer
    from uavflow.sweeps import parse_spec, plan_sweep
    from uavflow.sweeps.ray_backend import _open_planned
    from uavflow.sweeps.spec import prepare_trial
    from uavflow.sweeps.trial import _create

    spec = {"name": "fam", "algos": ["ppo"], "seeds": [0],
            "flows": [{"name": "cities", "train": str(family)}], "steps": 320,
            "overrides": {"agent.num_envs": 8, "agent.rollout_steps": 40,
                          "agent.minibatch_size": 160, "env.max_steps": 4,
                          "eval_env.max_steps": 4},
            "training": {"eval_every": 1, "eval_episodes": 8, "eval_envs": 8,
                         "checkpoint_every": 1},
            "resources": {"cpus": 1, "torch_threads": 1}}
    plan = plan_sweep(parse_spec(spec), tmp_path / "sweeps")
    cfg = plan.configs["ppo-s0"]
    assert (cfg.flow.split, cfg.eval_flow.split) == ("train", "val")
    want = json.loads(json.dumps(plan.flow("cities").planned()))
    flow = _open_planned("cities", want)
    assert [lay.name for lay in flow.eval_field] == ["L001"]
    trial = plan.trials[0]
    prepared = prepare_trial(trial, flow)
    plan.sweep_dir.mkdir(parents=True)
    _create(plan.sweep_dir / trial.id, prepared, ["test"])
    assert Trainer(plan.sweep_dir / trial.id, prepared).run().status == "finished"
    # its report: the selected checkpoint tested on the test cities, beside the straight
    # baseline on the same episodes (the planner plans on one record: left out)
    from uavflow.sweeps.spec import SWEEP_FILE

    (plan.sweep_dir / SWEEP_FILE).write_text(json.dumps(plan.document()))
    out = tmp_path / "report"
    code, stdout, err = run_cli(monkeypatch, capsys, "sweep", "report", plan.sweep_dir, "--out",
                                out, "-n", 40, "--select-episodes", 10, "--no-figure", "--json")
    assert code == 0, err
    report = json.loads((out / "report.json").read_text())
    (row,) = [r for c in report["cells"] if c.get("algo") == "ppo" for r in c["runs"]]
    assert row["checkpoint"] == "selected"
    test = json.loads((Path(row["run"]) / "eval" / "test-selected-n40-s0.json").read_text())
    assert test["flow"]["split"] == "test" and sorted(test["summary"]["by_layout"]) == [
        "L002", "paper"]
    assert [b["name"] for b in report["baselines"]] == ["straight"]
    code, _, err = run_cli(monkeypatch, capsys, "eval", plan.sweep_dir / trial.id, "-c", "last",
                           "-n", 4, "--reference")
    one_line_error((code, "", err), "flew the test cities of family", "one record")
