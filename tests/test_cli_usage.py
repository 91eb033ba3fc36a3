"""The installed ``uavflow`` script keeps the README's promises (issue #11).

Usage errors are one ``error:`` line and exit 2, a bare group too; output to a
pipe is never wrapped (paths and commands whole, plain progress lines); ``uavflow eval`` of
a run that never evaluated falls back to its last checkpoint. The subprocess tests run the
console script itself, as a user does, with stdout and stderr both pipes.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.cli_helpers import run_cli
from tests.tiny_run import flow_file

UAVFLOW = Path(sys.executable).parent / "uavflow"
#: A tiny PPO: 80 env steps per iteration.
AGENT = {"num_envs": 4, "rollout_steps": 20, "minibatch_size": 40}


def uavflow(*args: object, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """Run the installed console script with stdout and stderr piped."""
    assert UAVFLOW.is_file(), f"{UAVFLOW} missing: pip install -e . first"
    return subprocess.run([str(UAVFLOW), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "COLUMNS": "80"})


def long_dir(base: Path) -> Path:
    """A directory whose path is well over 100 characters (rich wraps pipes at 80)."""
    path = base / ("p" * 60) / ("q" * 50)
    path.mkdir(parents=True)
    return path


def assert_usage_error(r: subprocess.CompletedProcess[str], what: str) -> None:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr + r.stdout, r.stderr
    assert r.stderr.startswith("error:") and 1 <= len(lines) <= 2, r.stderr
    assert what in lines[0], r.stderr


# One invocation per kind of parser error, through the real script (each costs a start-up).
@pytest.mark.parametrize("args, what", [
    (["nosuchcmd"], "no such command 'nosuchcmd'"),
    (["--nosuch"], "no such option: --nosuch"),
    (["flow", "info"], "missing argument"),
    (["eval", "RUN", "-n", "0"], "'--episodes'"),
    (["train", "--steps", "abc"], "'--steps'"),
])
def test_parser_errors_are_one_line_and_exit_2(args, what):
    assert_usage_error(uavflow(*args), what)


def test_bare_uavflow_is_a_usage_error_naming_the_commands():
    r = uavflow()
    assert r.returncode == 2 and r.stdout == "" and "Traceback" not in r.stderr
    (line,) = r.stderr.strip().splitlines()
    head, _, rest = line.partition("; choose one of ")
    names, _, hint = rest.partition(" (")
    assert head == "error: missing command" and hint == "see uavflow --help)"
    assert {"compare", "eval", "flow", "ingest", "plot", "select", "train",
            "validate"} <= set(names.split(", "))


def test_a_bare_sub_group_is_a_usage_error(monkeypatch, capsys):
    code, out, err = run_cli(monkeypatch, capsys, "flow")
    assert code == 2 and out == ""
    assert err.strip() == ("error: missing command; choose one of generate, info, show "
                           "(see uavflow flow --help)")


# The rest of the list, in-process (no start-up cost; the same main()).
@pytest.mark.parametrize("args, what", [
    (["plot"], "missing argument"),
    (["eval", "--checkpoint"], "'--checkpoint' requires an argument"),
    (["eval", "RUN", "--envs", "0"], "'--envs'"),
    (["eval", "RUN", "-n", "abc"], "'--episodes'"),
    (["train", "--seed", "x"], "'--seed'"),
    (["select", "RUN", "-k", "0"], "'--candidates'"),
    (["evl"], "did you mean 'eval'"),
])
def test_more_parser_errors_in_process(args, what, monkeypatch, capsys):
    code, out, err = run_cli(monkeypatch, capsys, *args)
    assert code == 2 and err.startswith("error:") and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1 and what in err.lower(), err


@pytest.fixture(scope="module")
def never_evaluated(tmp_path_factory) -> Path:
    """A 2-iteration run whose training never evaluated: last.pt but no best.pt."""
    from uavflow.runs import prepare, start_run

    base = long_dir(tmp_path_factory.mktemp("cli"))
    spec = {"algo": "ppo", "seed": 0, "agent": AGENT, "env": {"max_steps": 15},
            "training": {"total_steps": 160, "eval_every": 1000, "eval_episodes": 4,
                         "eval_envs": 4, "checkpoint_every": 1000}}
    run = start_run(prepare(spec, flow_file(base)), base / "runs").run().run_dir
    assert (run / "checkpoints" / "last.pt").is_file()
    assert not (run / "checkpoints" / "best.pt").exists()
    return run


def test_eval_of_a_run_that_never_evaluated_uses_last_and_prints_whole_lines(never_evaluated):
    run = never_evaluated
    r = uavflow("eval", run, "-n", "4", "--envs", "4")
    assert r.returncode == 0, r.stderr
    err = r.stderr.splitlines()
    assert ("note: run has no 'best' checkpoint (it never evaluated during training); "
            "evaluating 'last'") in err, r.stderr
    json_path = run / "eval" / "last-flow-s0.json"
    assert json.loads(json_path.read_text())["pilot"]["checkpoint"] == "last"
    assert any(line.startswith(f"wrote {json_path}, ") for line in err), r.stderr
    title = r.stdout.splitlines()[0]
    assert title == f"ppo last ({run.name}) — 4 episodes, seed 0, deterministic, flow flow.nc"
    assert "…" not in r.stdout + r.stderr
    widths = {len(line) for line in r.stdout.splitlines()[1:]}
    assert len(widths) == 1, r.stdout  # every row of the table as wide as its border


def test_explicit_best_still_means_best(never_evaluated, monkeypatch, capsys):
    code, _out, err = run_cli(monkeypatch, capsys, "eval", never_evaluated, "-c", "best")
    assert code == 2 and "has no checkpoint 'best'" in err and "available: last" in err, err


def test_flow_info_prints_a_long_path_whole(tmp_path):
    from tests.test_dataset import paper_like
    from uavflow.flow import save_flow

    path = save_flow(paper_like(), long_dir(tmp_path) / "f.nc")
    r = uavflow("flow", "info", path)
    assert r.returncode == 0, r.stderr
    assert str(path) in r.stdout.splitlines(), r.stdout
    assert "…" not in r.stdout


def test_interrupted_train_prints_progress_lines_and_a_whole_resume_command(tmp_path):
    base = long_dir(tmp_path)
    runs = base / "runs"
    proc = subprocess.Popen(
        [str(UAVFLOW), "train", "--algo", "ppo", "--flow", str(flow_file(base)), "--runs-dir",
         str(runs), "--steps", "1000000", "--set", f"agent={json.dumps(AGENT)}",
         "--set", "training.eval_every=1000"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "COLUMNS": "80"})
    try:
        deadline = time.monotonic() + 120
        while not list(runs.glob("*/checkpoints/last.pt")):  # training is under way
            assert proc.poll() is None and time.monotonic() < deadline, "train did not start"
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)  # finishes the iteration, checkpoints, exits 130
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    run = out.strip()
    lines = err.splitlines()
    assert any(line.endswith(f"Resume: uavflow train --resume {run}") for line in lines), err
    assert any(line.startswith("train ") and "/1,000,000 steps" in line for line in lines), err
    assert any(line.startswith(f"ppo run {run} (") for line in lines), err
    assert "…" not in err and "━" not in err, err


def test_eval_with_a_foreign_checkpoint_is_one_safe_line(never_evaluated, tmp_path,
                                                         monkeypatch, capsys):
    bad = tmp_path / "bad.pt"
    torch.save(np.zeros(3), bad)
    code, _out, err = run_cli(monkeypatch, capsys, "eval", never_evaluated, "-c", bad)
    assert code == 2 and err.startswith("error:") and len(err.strip().splitlines()) == 1, err
    assert "is not a uavflow checkpoint" in err and "weights_only" not in err, err


@pytest.mark.parametrize("command", [["sweep", "report"], ["ingest"], ["sweep", "run"]])
def test_help_paragraphs_wrap_at_the_terminal_width_not_the_source_width(command):
    # typer keeps a docstring's single newlines: wrapped at 90 in the source, a paragraph
    # would break twice per line at 80 columns (a long line, then a stub of a few words).
    r = uavflow(*command, "--help")
    assert r.returncode == 0, r.stderr
    paragraphs: list[list[str]] = [[]]
    for line in r.stdout.split("╭")[0].splitlines():  # the text above the option panels
        if line.strip():
            paragraphs[-1].append(line.rstrip())
        elif paragraphs[-1]:
            paragraphs.append([])
    assert len(paragraphs) >= 3  # usage, the first line, the description
    for lines in paragraphs:
        assert all(len(ln) <= 80 for ln in lines), lines
        # Every line but a paragraph's last fills most of the width.
        assert all(len(ln) > 55 for ln in lines[:-1]), lines


def test_reflow_keeps_lists_and_indented_blocks():
    from uavflow.cli import reflow

    text = """First line.

    A paragraph
    on two lines.

    - item one
    - item two

        indented code
        stays"""
    assert reflow(text).split("\n\n") == [
        "First line.", "A paragraph on two lines.", "- item one\n- item two",
        "    indented code\n    stays"]


def _all_commands() -> list[list[str]]:
    """Every command path of the CLI (groups too), from the click tree typer builds."""
    import typer.main

    from uavflow.cli import app

    found: list[list[str]] = []

    def walk(cmd, path: list[str]) -> None:
        found.append(path)
        for name, sub in getattr(cmd, "commands", {}).items():
            walk(sub, [*path, name])

    walk(typer.main.get_command(app), [])
    return found


def test_help_shows_what_to_type_not_python_types(monkeypatch, capsys):
    # typer's rich help labels a flag <bool> and a list option <list[str]>: a user types
    # neither. Flags show no type, list options their form, variadic arguments their element.
    commands = _all_commands()
    assert len(commands) >= 15
    for path in commands:
        code, out, _err = run_cli(monkeypatch, capsys, *path, "--help")
        assert code == 0, path
        assert "<bool>" not in out and "list[" not in out, (path, out)
    _code, out, _err = run_cli(monkeypatch, capsys, "train", "--help")
    assert "--set" in out and "KEY.SUB=VALUE" in out
    _code, out, _err = run_cli(monkeypatch, capsys, "ingest", "--help")
    assert "XMIN,XMAX," in out
    assert re.search(r"inputs\.\.\.\s+<path>", out), out


def test_installed_help_of_flags_and_lists():
    r = uavflow("eval", "--help")
    assert r.returncode == 0, r.stderr
    line = next(ln for ln in r.stdout.splitlines() if "--stochastic" in ln)
    assert "<" not in line.split("Sample")[0], line
    assert "KEY.SUB=VALUE" in r.stdout and "<bool>" not in r.stdout


def test_eval_without_a_run_names_every_policy():
    r = uavflow("eval")
    assert r.returncode == 2 and r.stderr.strip() == (
        "error: give a run directory, or --policy straight|planner|optimal for a baseline")


def test_default_output_folders_are_ignored_by_git():
    # Following the README must leave the checkout clean, or every report says "+dirty".
    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        pytest.skip("not a git checkout")
    written = ["runs/20261224-000000-ppo-0a1b2c/metrics.csv", "runs/compare/compare.png",
               "runs/baselines/straight.json", "runs/default_flow.png",
               "sweeps/smoke/report/report.md", "tunes/tune_ppo/best_config.json",
               "urban_train.nc", "urban_train.png", "urban_train.gif", "pv.nc",
               "report_decline/report.md", "flows/urban3d_train.nc", "flows3d/x.nc"]
    r = subprocess.run(["git", "check-ignore", "--no-index", *written], cwd=root,
                       capture_output=True, text=True)
    assert sorted(r.stdout.split()) == sorted(written), r.stdout
    kept = ["src/uavflow/sweeps/report/sweep.py", "src/uavflow/runs/trainer.py",
            "benchmarks/results/memory_ablation/curves.png", "docs/figures/x.png"]
    r = subprocess.run(["git", "check-ignore", "--no-index", *kept], cwd=root,
                       capture_output=True, text=True)
    assert r.stdout == "", r.stdout  # the code and the committed figures are not ignored


def test_agent_preset_flag_picks_the_preset_and_refuses_a_wrong_one_in_one_line(tmp_path):
    """``uavflow train --agent-preset NAME`` is ``--set preset=NAME``: the run's agent is
    the preset's (`paper`'s lr 1e-4, not `default`'s 1e-3); an unknown name, or one that
    contradicts the config file's, is one line and exit 2 before any run folder."""
    from typing import get_args

    from uavflow.agents.config import PRESET_ALIASES, PresetName
    from uavflow.cli.train import AGENT_PRESETS

    assert set(AGENT_PRESETS) == set(get_args(PresetName)) - set(PRESET_ALIASES)
    flow = flow_file(tmp_path)
    r = uavflow("train", "--algo", "ppo", "--agent-preset", "paper", "--flow", flow,
                "--runs-dir", tmp_path / "runs", "--steps", 80, "--set",
                f"agent={json.dumps(AGENT)}", "--set", "training.eval_episodes=4", "--set",
                "training.eval_envs=4", "-q")
    assert r.returncode == 0, r.stderr
    config = json.loads((Path(r.stdout.strip().splitlines()[-1]) / "config.json").read_text())
    assert config["agent"]["lr"] == 1e-4
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"algo": "ppo", "preset": "default"}))
    for args, said in ((["--agent-preset", "nope"], "unknown agent preset 'nope'"),
                       (["--agent-preset", "paper", "--config", cfg], "contradicts")):
        bad = uavflow("train", "--algo", "ppo", *args, "--flow", flow, "--runs-dir",
                      tmp_path / "bad", "--steps", 80)
        lines = [ln for ln in bad.stderr.splitlines() if ln.strip()]
        assert bad.returncode == 2 and len(lines) == 1 and said in lines[0], bad.stderr
    assert not (tmp_path / "bad").exists()
