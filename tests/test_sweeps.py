"""``uavflow sweep`` and ``uavflow tune``: the specs, trial ids, refusals, and real runs on
Ray (embedded, and a two-node cluster on loopback that loses a node).

The Ray tests skip where Ray is not installed, and fail when ``CI`` is set (CI installs it).
Every Ray process of these tests talks to loopback addresses only. The two longest (the
cluster with a node killed, and a search) are marked ``slow``.
"""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.cli_helpers import run_cli
from tests.tiny_run import flow_file as make_flow_file
from uavflow.errors import ConfigError
from uavflow.sweeps import parse_spec, plan_sweep, run_sweep
from uavflow.sweeps.spec import (
    SWEEP_FILE,
    check_unchanged,
    expand_trials,
    format_value,
)

UAVFLOW = Path(sys.executable).parent / "uavflow"
TINY_AGENT = {"agent.num_envs": 8, "agent.rollout_steps": 40, "agent.minibatch_size": 160}
TINY_TRAINING = {"eval_every": 1, "eval_episodes": 8, "eval_envs": 8, "checkpoint_every": 1}
ITERATION = 320  # env steps per iteration of TINY_AGENT


def need_ray() -> None:
    """Skip without Ray, except in CI, where its absence is a failure."""
    if importlib.util.find_spec("ray") is None:
        msg = "Ray is not installed (pip install -e '.[dev]' installs ray[tune])"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)


def clean_env() -> dict[str, str]:
    """This process's environment without Ray's and Tune's settings."""
    return {k: v for k, v in os.environ.items() if not k.startswith(("RAY_", "TUNE_"))}


def uavflow(*args: object, timeout: float = 240, cwd: Path | None = None
            ) -> subprocess.CompletedProcess[str]:
    """The installed console script, in a subprocess."""
    return subprocess.run([str(UAVFLOW), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env=clean_env())


@pytest.fixture(scope="module")
def flow(tmp_path_factory) -> Path:
    return make_flow_file(tmp_path_factory.mktemp("sweep-flow"))


def spec_dict(flow: Path, **changes) -> dict:
    spec = {"name": "tiny", "algos": ["ppo"], "seeds": [0, 1],
            "flows": [{"name": "synth", "train": str(flow)}], "steps": 3 * ITERATION,
            "overrides": dict(TINY_AGENT), "training": dict(TINY_TRAINING),
            "resources": {"cpus": 1, "torch_threads": 1}}
    spec.update(changes)
    return spec


def write_spec(path: Path, spec: dict) -> Path:
    """As YAML (JSON is a subset of YAML, so any .yaml reader takes it)."""
    path.write_text(json.dumps(spec, indent=1))
    return path


# -- the spec and the trials ------------------------------------------------------------------
def test_grid_expands_to_readable_deterministic_ids(flow):
    spec = parse_spec(spec_dict(flow, algos=["ppo-lstm", "ppo"], seeds=[0, 2], grid={
        "env.sensors.motion": [False, True], "agent.lr": [1e-4, 3e-4]},
        steps={"ppo-lstm": 640, "ppo": 960}))
    trials = expand_trials(spec, ["synth"])
    assert len(trials) == 2 * 2 * 2 * 2
    ids = [t.id for t in trials]
    assert ids[:3] == ["ppo-lstm-motion=false-lr=0.0001-s0", "ppo-lstm-motion=false-lr=0.0001-s2",
                       "ppo-lstm-motion=false-lr=0.0003-s0"]
    assert ids[-1] == "ppo-motion=true-lr=0.0003-s2"
    assert ids == [t.id for t in expand_trials(spec, ["synth"])]
    t = trials[-1]
    assert t.run_spec["env"] == {"sensors": {"motion": True}}
    assert t.run_spec["agent"] == {"num_envs": 8, "rollout_steps": 40, "minibatch_size": 160,
                                   "lr": 3e-4}
    assert t.run_spec["training"]["total_steps"] == 960 and t.run_spec["seed"] == 2
    assert trials[0].run_spec["training"]["total_steps"] == 640
    two_flows = expand_trials(spec, ["a", "b"])
    assert two_flows[0].id == "ppo-lstm-motion=false-lr=0.0001-flow=a-s0"
    assert len({t.cell for t in trials}) == len(trials) // 2  # seeds share a cell


def test_shared_key_names_are_spelt_out_and_values_made_safe(flow):
    spec = parse_spec(spec_dict(flow, grid={"env.reward.alpha": [1], "agent.alpha": ["a/b"]}))
    # (agent.alpha is not a real field: expansion does not resolve, planning would refuse it)
    (t, _) = expand_trials(spec, ["synth"])
    assert t.id == "ppo-env.reward.alpha=1-agent.alpha=a_b-s0"
    assert format_value([1, 2]) == "_1_2_" and format_value(0.5) == "0.5"


def test_ids_that_collide_are_refused(flow):
    spec = parse_spec(spec_dict(flow, grid={"env.name": ["a/b", "a_b"]}))
    with pytest.raises(ConfigError, match="same id"):
        expand_trials(spec, ["synth"])


@pytest.mark.parametrize("change, message", [
    ({"algos": ["ppo", "sac"]}, "unknown algo 'sac'"),
    ({"bogus": 1}, "at bogus: unknown key"),
    ({"resources": {"gpus": 1}}, "at resources.gpus: unknown key"),
    ({"overrides": {"seed": 3}}, "'seed' cannot be overridden"),
    ({"overrides": {"training.total_steps": 3}}, "cannot be overridden; the spec's steps"),
    ({"training": {"threads": 2}}, "training.threads is set by resources.torch_threads"),
    ({"steps": {"ppo-lstm": 10}}, "steps must give every algo"),
    ({"grid": {"agent.lr": []}}, "grid key 'agent.lr' has no values"),
    ({"name": "../escape"}, "at name"),
    ({"seeds": [1, 1]}, "a seed is listed twice"),
])
def test_bad_specs_are_refused_with_one_message(flow, change, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_spec(spec_dict(flow, **change))


def test_planning_checks_every_trial_config(flow, tmp_path):
    bad = parse_spec(spec_dict(flow, grid={"agent.epochs": [1, 0]}))
    with pytest.raises(ConfigError, match=r"trial ppo-epochs=0-s0: invalid config at agent"):
        plan_sweep(bad, tmp_path)
    plan = plan_sweep(parse_spec(spec_dict(flow)), tmp_path / "sweeps")
    assert [t.id for t in plan.trials] == ["ppo-s0", "ppo-s1"]
    assert plan.sweep_dir == (tmp_path / "sweeps" / "tiny").resolve()
    cfg = plan.configs["ppo-s1"]
    assert cfg.seed == 1 and cfg.agent.num_envs == 8 and cfg.training.total_steps == 960
    assert cfg.flow.path == str(flow.resolve()) and len(cfg.flow.content["variable u"]) == 16
    assert not (tmp_path / "sweeps").exists()


def test_a_changed_spec_is_refused_naming_the_change(flow, tmp_path):
    plan = plan_sweep(parse_spec(spec_dict(flow)), tmp_path)
    stored = json.loads(json.dumps(plan.document()))
    check_unchanged(stored, plan)  # the same spec goes on
    more_cpus = plan_sweep(parse_spec(spec_dict(flow, resources={"cpus": 2})), tmp_path)
    check_unchanged(stored, more_cpus)  # CPUs per trial only schedule
    changed = plan_sweep(parse_spec(spec_dict(flow, seeds=[0, 1, 2], steps=640)), tmp_path)
    with pytest.raises(ConfigError) as info:
        check_unchanged(stored, changed)
    text = str(info.value)
    assert "seeds [0, 1] -> [0, 1, 2]" in text and "steps 960 -> 640" in text
    assert "\n" not in text
    # Through run_sweep: refused before Ray is even imported, nothing written.
    plan.sweep_dir.mkdir()
    (plan.sweep_dir / SWEEP_FILE).write_text(json.dumps(stored))
    before = sorted(p.name for p in plan.sweep_dir.iterdir())
    with pytest.raises(ConfigError, match="was started with another spec"):
        run_sweep(changed)
    assert sorted(p.name for p in plan.sweep_dir.iterdir()) == before


def test_a_changed_flow_record_is_refused(flow, tmp_path):
    other = make_flow_file(tmp_path, frames=13)
    plan = plan_sweep(parse_spec(spec_dict(other)), tmp_path)
    stored = json.loads(json.dumps(plan.document()))
    stored["flows"][0]["train"]["content"]["variable u"] = "0" * 16
    with pytest.raises(ConfigError, match=r"flows\.synth\.train\.content\.variable u"):
        check_unchanged(stored, plan)


def test_a_worker_reads_a_flow_once_and_refuses_a_changed_record(tmp_path, monkeypatch):
    """Actors are reused from trial to trial: the second trial of a slot takes the records
    the first opened, after checking that their content still is the planned one."""
    import uavflow.sweeps.spec as spec_module
    from uavflow.errors import UavflowError
    from uavflow.sweeps.ray_backend import _open_planned
    from uavflow.sweeps.spec import open_flows, open_planned

    path = make_flow_file(tmp_path, frames=13)
    want = open_flows("synth", path, path).planned()
    opened = []
    monkeypatch.setattr(spec_module, "open_planned",
                        lambda *a: opened.append(a) or open_planned(*a))
    first = _open_planned("synth", want)
    assert _open_planned("synth", want) is first and len(opened) == 1
    make_flow_file(tmp_path, frames=13, amplitude=0.3)  # the same name, other velocities
    with pytest.raises(UavflowError, match="changed since the sweep was planned: variable u"):
        _open_planned("synth", want)


def test_without_ray_one_line_says_how_to_install_it(flow, tmp_path, monkeypatch, capsys):
    for key in ("RAY_USAGE_STATS_ENABLED", "RAY_AIR_NEW_OUTPUT", "RAY_DEDUP_LOGS",
                "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "TUNE_DISABLE_AUTO_CALLBACK_LOGGERS",
                "RAY_ADDRESS"):
        monkeypatch.setenv(key, "")  # so that monkeypatch restores it (here: unset) after
        monkeypatch.delenv(key)
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    spec = write_spec(tmp_path / "s.yaml", spec_dict(flow))
    code, out, err = run_cli(monkeypatch, capsys, "sweep", "run", spec,
                             "--sweeps-dir", tmp_path / "sweeps")
    assert code == 2
    assert err.strip().splitlines() == [err.strip()] and err.startswith("error: uavflow sweep "
                                                                        "needs Ray Tune")
    assert "pip install 'ray[tune]>=2.61,<2.62'" in err
    assert not (tmp_path / "sweeps" / "tiny").exists()


def test_importing_the_cli_does_not_import_ray():
    code = ("import sys, uavflow, uavflow.cli, uavflow.sweeps, uavflow.sweeps.spec; "
            "print('ray' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert out.strip() == "False"


# -- bad input through the console script ---------------------------------------------------------
@pytest.mark.parametrize("case", ["unknown key", "unknown algo", "bad flow", "unknown field",
                                  "not yaml"])
def test_a_bad_spec_is_one_line_exit_2_and_no_sweep_dir(case, flow, tmp_path):
    spec = spec_dict(flow)
    if case == "unknown key":
        spec["trainig"] = {"eval_every": 1}
    elif case == "unknown algo":
        spec["algos"] = ["dqn"]
    elif case == "bad flow":
        junk = tmp_path / "junk.nc"
        junk.write_bytes(b"not a netCDF file at all")
        spec["flows"] = [str(junk)]
    elif case == "unknown field":
        spec["grid"] = {"agent.no_such_field": [1, 2]}
    path = write_spec(tmp_path / "spec.yaml", spec)
    if case == "not yaml":
        path.write_text("name: [unclosed\n")
    sweeps = tmp_path / "sweeps"
    r = uavflow("sweep", "run", path, "--sweeps-dir", sweeps, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    expected = {"unknown key": "at trainig: unknown key", "unknown algo": "unknown algo 'dqn'",
                "bad flow": "junk.nc", "unknown field": "no_such_field",
                "not yaml": "is not valid YAML"}[case]
    assert expected in lines[0]
    assert not sweeps.exists()


# -- real sweeps on Ray ---------------------------------------------------------------------------
def reference_metrics(plan, trial_id: str, where: Path) -> str:
    """metrics.csv of the same trial trained uninterrupted by the plain trainer."""
    from uavflow.runs import prepare, start_run

    trial = next(t for t in plan.trials if t.id == trial_id)
    flow = plan.flow(trial.flow)
    trainer = start_run(prepare(trial.run_spec, flow.train.path, flow.eval.path), where)
    trainer.run()
    return (trainer.run_dir / "metrics.csv").read_text()


@pytest.fixture(scope="module")
def tiny_sweep(tmp_path_factory):
    """A 2-trial sweep on the embedded Ray (2 CPUs); trial s1 was interrupted after one
    iteration before the sweep started, so the sweep resumes it.

    Made once per test session, also under pytest-xdist: the first worker runs it, under a
    lock, in the base folder all workers share; the others read what it left.
    """
    need_ray()
    from filelock import FileLock

    base = tmp_path_factory.getbasetemp()
    # Under xdist each worker's base folder sits in the session's; else it is the session's.
    root = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "tiny_sweep"
    root.mkdir(exist_ok=True)
    with FileLock(str(root / ".lock")):
        flow = root / "flow.nc"
        if not flow.is_file():
            make_flow_file(root)
        plan = plan_sweep(parse_spec(spec_dict(flow)), root / "sweeps")
        spec = write_spec(root / "tiny.yaml", spec_dict(flow))
        done = root / "run.json"
        if not done.is_file():
            _interrupted_trial(plan, "ppo-s1")
            r = uavflow("sweep", "run", spec, "--sweeps-dir", root / "sweeps", "--num-cpus", 2)
            done.write_text(json.dumps({"returncode": r.returncode, "stdout": r.stdout,
                                        "stderr": r.stderr}))
        run = subprocess.CompletedProcess([], **json.loads(done.read_text()))
    return {"plan": plan, "spec": spec, "run": run, "tmp": tmp_path_factory.mktemp("ref")}


def _interrupted_trial(plan, trial_id: str) -> None:
    """The trial's run directory after one iteration, as a Ctrl-C would leave it."""
    from uavflow.runs.trainer import Trainer
    from uavflow.sweeps.spec import prepare_trial
    from uavflow.sweeps.trial import _create

    trial = next(t for t in plan.trials if t.id == trial_id)
    plan.sweep_dir.mkdir(parents=True, exist_ok=True)
    prepared = prepare_trial(trial, plan.flow(trial.flow))
    _create(plan.sweep_dir / trial.id, prepared, ["test"])
    assert Trainer(plan.sweep_dir / trial.id, prepared).run(max_iterations=1).status == "stopped"


def test_sweep_trains_standard_run_directories(tiny_sweep):
    r, plan = tiny_sweep["run"], tiny_sweep["plan"]
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == str(plan.sweep_dir)
    assert "embedded Ray: 1 node(s), 2 CPU(s)" in r.stderr
    doc = json.loads((plan.sweep_dir / SWEEP_FILE).read_text())
    assert [t["id"] for t in doc["trials"]] == ["ppo-s0", "ppo-s1"]
    for tid in ("ppo-s0", "ppo-s1"):
        run = plan.sweep_dir / tid
        for name in ("config.json", "facts.json", "metrics.csv", "timing.csv",
                     "checkpoints/last.pt", "checkpoints/best.pt", "sweep_facts.json"):
            assert (run / name).is_file(), f"{tid}: {name}"
        config = json.loads((run / "config.json").read_text())
        assert config == doc["trials"][int(tid[-1])]["config"]
        rows = (run / "metrics.csv").read_text().splitlines()
        assert len(rows) == 1 + 3
        facts = json.loads((run / "sweep_facts.json").read_text())
        assert facts["finished"] is True and facts["final"]["env_steps"] == 3 * ITERATION
        assert facts["node"]["node_ip"] == "127.0.0.1" and facts["node"]["node_id"]
        # the trial trains at the driver's priority, not at Ray's worker niceness of 15
        assert facts["node"]["niceness"] == os.nice(0)
        assert f"{tid}: finished" in r.stderr.replace("trial ", "")
    assert not list(plan.sweep_dir.glob(".staging-*"))


def test_sweep_runs_are_those_of_the_trainer_and_resume_exactly(tiny_sweep):
    plan, tmp = tiny_sweep["plan"], tiny_sweep["tmp"]
    for tid in ("ppo-s0", "ppo-s1"):
        want = reference_metrics(plan, tid, tmp / "reference")
        assert (plan.sweep_dir / tid / "metrics.csv").read_text() == want, tid
    attempts = json.loads((plan.sweep_dir / "ppo-s1" / "sweep_facts.json").read_text())[
        "attempts"]
    assert [(a["kind"], a["from_env_steps"]) for a in attempts] == [("resume", ITERATION)]
    sessions = json.loads((plan.sweep_dir / "ppo-s1" / "facts.json").read_text())["sessions"]
    assert [s["kind"] for s in sessions] == ["start", "resume"]


def test_rerunning_a_finished_sweep_does_no_training(tiny_sweep):
    plan, spec = tiny_sweep["plan"], tiny_sweep["spec"]
    # What training writes (not eval/ nor checkpoints/selected.*, which the report adds).
    files = {p: p.stat().st_mtime_ns for tid in ("ppo-s0", "ppo-s1")
             for p in (plan.sweep_dir / tid).rglob("*")
             if p.is_file() and "eval" not in p.parts and not p.stem.startswith("selected")}
    assert len(files) >= 2 * 9
    r = uavflow("sweep", "run", spec, "--sweeps-dir", plan.sweep_dir.parent, "--num-cpus", 2)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "2 trial(s) had finished before: skipped" in r.stderr
    assert "embedded Ray" not in r.stderr  # nothing left to run: Ray is not even started
    assert {p: p.stat().st_mtime_ns for p in files} == files


# -- a two-node cluster on loopback -----------------------------------------------------------
def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _processes_in(folders: list[Path]) -> set[int]:
    """Live processes whose working directory is one of ``folders``, and their descendants
    (Ray's processes inherit the cwd of the ``ray start`` that made them)."""
    table: dict[int, tuple[int, str]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            cwd = os.readlink(f"/proc/{entry}/cwd")
        except OSError:
            continue
        if stat[0] != "Z":
            table[int(entry)] = (int(stat[1]), cwd)
    roots = {str(f.resolve()) for f in folders}
    found = {pid for pid, (_, cwd) in table.items() if cwd in roots}
    grew = True
    while grew:
        new = {pid for pid, (ppid, _) in table.items() if ppid in found} - found
        grew = bool(new)
        found |= new
    return found - {os.getpid(), os.getppid()}


def _kill(pids: set[int]) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in pids:
            try:
                os.kill(pid, sig)
            except (ProcessLookupError, PermissionError):
                pass
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(Path(f"/proc/{p}").exists() and not
                                                  _zombie(p) for p in pids):
            time.sleep(0.1)


def _zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


@pytest.fixture
def loopback_cluster(tmp_path):
    """A head node at 127.0.0.2 and a worker node at 127.0.0.3, one CPU each, started with
    ``ray start`` and torn down by the PIDs they started. (Ray replaces 127.0.0.1 by the
    machine's outward address when a cluster has several nodes; other loopback addresses
    it keeps.)"""
    need_ray()
    import tempfile

    head_dir, worker_dir = tmp_path / "head", tmp_path / "worker"
    head_dir.mkdir()
    worker_dir.mkdir()
    temp = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # short: Ray's socket paths
    port = _free_port("127.0.0.2")
    ray = str(Path(sys.executable).parent / "ray")
    # A node that stops answering is declared dead after ~2 s instead of ~15 s.
    env = {**clean_env(), "RAY_USAGE_STATS_ENABLED": "0", "RAY_health_check_period_ms": "500",
           "RAY_health_check_timeout_ms": "500", "RAY_health_check_failure_threshold": "3"}
    common = ["--num-cpus=1", "--disable-usage-stats",
              f"--ray-client-server-port={_free_port('127.0.0.2')}"]
    def start(args: list[str], cwd: Path) -> None:
        r = subprocess.run([ray, "start", *args], cwd=cwd, env=env, capture_output=True,
                           text=True, timeout=90)
        if r.returncode:
            pytest.fail(f"ray start {' '.join(args)} failed: {(r.stdout + r.stderr)[-1500:]}")

    try:
        start(["--head", "--node-ip-address=127.0.0.2", f"--port={port}",
               "--include-dashboard=false", f"--temp-dir={temp}", *common], head_dir)
        start([f"--address=127.0.0.2:{port}", "--node-ip-address=127.0.0.3", "--num-cpus=1",
               "--disable-usage-stats"], worker_dir)
        yield {"address": f"127.0.0.2:{port}", "head": head_dir, "worker": worker_dir}
    finally:
        _kill(_processes_in([head_dir, worker_dir]))
        import shutil

        shutil.rmtree(temp, ignore_errors=True)


@pytest.mark.slow
def test_a_two_node_sweep_runs_on_both_and_survives_losing_one(flow, loopback_cluster,
                                                               tmp_path):
    """Both trials start, one on each node; the worker node is killed (SIGKILL to its raylet
    and workers) while its trial trains; that trial resumes from its last checkpoint on the
    head node and ends with exactly the metrics of an uninterrupted run."""
    iterations = 30
    spec_data = spec_dict(flow, name="fault", steps=iterations * ITERATION)
    spec = write_spec(tmp_path / "fault.yaml", spec_data)
    sweep = tmp_path / "sweeps" / "fault"
    proc = subprocess.Popen([str(UAVFLOW), "sweep", "run", spec, "--sweeps-dir", sweep.parent,
                             "--address", loopback_cluster["address"]],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=clean_env())
    victim, rows_at_kill = None, 0
    try:
        deadline = time.monotonic() + 180
        while victim is None and time.monotonic() < deadline and proc.poll() is None:
            for tid in ("ppo-s0", "ppo-s1"):
                facts = sweep / tid / "sweep_facts.json"
                metrics = sweep / tid / "metrics.csv"
                if not (facts.is_file() and metrics.is_file()):
                    continue
                node = json.loads(facts.read_text())["node"]["node_ip"]
                rows = len(metrics.read_text().splitlines()) - 1
                if node == "127.0.0.3" and rows >= 3:
                    _kill_now(_processes_in([loopback_cluster["worker"]]))
                    victim, rows_at_kill = tid, rows
                    break
            time.sleep(0.05)
        out, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert victim is not None, "the worker node's trial never got going"
    assert rows_at_kill < iterations, "the trial finished before the node was killed"
    assert proc.returncode == 0, err[-3000:]
    assert "2 node(s), 2 CPU(s)" in err
    starts = {}
    for tid in ("ppo-s0", "ppo-s1"):
        facts = json.loads((sweep / tid / "sweep_facts.json").read_text())
        assert facts["finished"] is True
        starts[tid] = facts["attempts"][0]["node_ip"]
    assert sorted(starts.values()) == ["127.0.0.2", "127.0.0.3"]
    attempts = json.loads((sweep / victim / "sweep_facts.json").read_text())["attempts"]
    assert [(a["kind"], a["node_ip"]) for a in attempts] == [("start", "127.0.0.3"),
                                                             ("resume", "127.0.0.2")]
    assert attempts[1]["from_env_steps"] >= 2 * ITERATION  # from its last checkpoint
    assert "status" not in attempts[0]  # the killed attempt never got to say how it ended
    plan = plan_sweep(parse_spec(spec_data), tmp_path / "sweeps")
    want = reference_metrics(plan, victim, tmp_path / "reference")
    got = (sweep / victim / "metrics.csv").read_text()
    assert got == want  # nothing lost, nothing duplicated, bit-identical
    assert [int(line.split(",")[0]) for line in got.splitlines()[1:]] == list(
        range(1, iterations + 1))


def _kill_now(pids: set[int]) -> None:
    """SIGKILL, as a machine that dies would."""
    assert pids
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


# -- the report -------------------------------------------------------------------------------
PAPER_COLUMNS = ("| agent | seeds | env steps / seed | SR % (ours) | CR % (ours) | SR % (paper) "
                 "| CR % (paper) | SR per seed (0 / 1 / ...) | CR per seed |")


def test_report_pools_the_selected_checkpoints_beside_the_baselines(tiny_sweep):
    plan = tiny_sweep["plan"]
    assert tiny_sweep["run"].returncode == 0
    r = uavflow("sweep", "report", "tiny", "--sweeps-dir", plan.sweep_dir.parent, "-n", 40,
                "--select-episodes", 16, "-k", 2, "--json", timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)
    (cell,) = doc["cells"]
    assert cell["label"] == "PPO" and cell["trials"] == ["ppo-s0", "ppo-s1"]
    assert cell["seeds"] == [0, 1] and doc["test"] == {"episodes": 40, "seed": 0,
                                                        "num_envs": 100}
    runs = cell["runs"]
    assert [t["checkpoint"] for t in runs] == ["selected", "selected"]
    for run in runs:
        selection = json.loads((Path(run["run"]) / "checkpoints" / "selected.json").read_text())
        assert selection["episodes"] == 16 and selection["seed"] == 2_000_003
        assert run["tests"]["selected"]["chosen"] == selection["selected"]
        assert run["success"]["n"] == 40
    assert cell["success"]["k"] == sum(run["success"]["k"] for run in runs)
    assert cell["success"]["n"] == 80
    assert cell["per_seed"]["success"] == [run["success"]["rate"] for run in runs]
    lo, hi = cell["crash"]["low"], cell["crash"]["high"]
    assert lo <= cell["crash"]["rate"] <= hi
    assert [b["name"] for b in doc["baselines"]] == ["straight", "planner"]
    base = json.loads((plan.sweep_dir / "report" / "baselines" / "planner-n40-s0.json"
                       ).read_text())
    test = json.loads((Path(runs[0]["run"]) / "eval" / "test-selected-n40-s0.json").read_text())
    assert base["flow"]["sha256"] == test["flow"]["sha256"] and base["env"] == test["env"]
    assert (base["seed"], base["num_envs"]) == (test["seed"], test["num_envs"])
    md = (plan.sweep_dir / "report" / "report.md").read_text()
    assert PAPER_COLUMNS in md and "| PPO | 2 | 960 |" in md
    runs_part = md[md.index("## Runs"):md.index("## Commands")]
    assert "| `ppo-s0` |" in runs_part and str(plan.sweep_dir) not in runs_part
    assert "rule 3" not in md and "the plan" not in md
    assert (plan.sweep_dir / "report" / "curves.png").stat().st_size > 1000
    assert json.loads((plan.sweep_dir / "report" / "report.json").read_text()) == doc


def _part_of(sweep_dir: Path, dest: Path, name: str, trials: list[str],
             lr: float | None = None) -> Path:
    """A copy of a sweep that holds only ``trials``, renamed (its training changed to
    ``lr`` when given), as a sweep split into parts, or a second experiment, would be."""
    import shutil

    doc = json.loads((sweep_dir / "sweep.json").read_text())
    doc["name"], doc["spec"]["name"] = name, name
    doc["trials"] = [t for t in doc["trials"] if t["id"] in trials]
    folder = dest / name
    folder.mkdir(parents=True)
    for t in doc["trials"]:
        shutil.copytree(sweep_dir / t["id"], folder / t["id"])
        if lr is not None:
            t["config"]["agent"]["lr"] = lr
    (folder / "sweep.json").write_text(json.dumps(doc))
    return folder


def test_report_over_several_sweeps_pools_a_split_sweep(tiny_sweep, tmp_path):
    plan = tiny_sweep["plan"]
    assert tiny_sweep["run"].returncode == 0
    a = _part_of(plan.sweep_dir, tmp_path / "sw", "part_a", ["ppo-s0"])
    b = _part_of(plan.sweep_dir, tmp_path / "sw", "part_b", ["ppo-s1"])
    _part_of(plan.sweep_dir, tmp_path / "sw", "other", ["ppo-s0"], lr=1e-5)
    r = uavflow("sweep", "report", "part_a", "part_b", "--sweeps-dir", tmp_path / "sw",
                timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--out" in r.stderr
    assert not (a / "report").exists()
    out = tmp_path / "table"
    r = uavflow("sweep", "report", a, "part_b", "other", "--sweeps-dir", tmp_path / "sw",
                "--out", out, "--title", "Two experiments", "-n", 40, "--select-episodes", 16,
                "-k", 2, "--json", timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)
    assert doc["sweeps"] == ["part_a", "part_b", "other"]
    split, changed = doc["cells"]  # trials that differ only in the seed share a cell
    assert split["label"] == "PPO [part_a + part_b]" and split["seeds"] == [0, 1]
    assert split["trials"] == ["part_a/ppo-s0", "part_b/ppo-s1"]
    assert changed["label"] == "PPO [other]" and changed["seeds"] == [0]
    assert split["success"]["n"] == 80 and b.is_dir()
    for run in split["runs"]:
        assert 0 <= run["validation_success"] <= 1
        metrics = (Path(run["run"]) / "metrics.csv").read_text().splitlines()
        col = metrics[0].split(",").index("eval_success_rate")
        evals = [r.split(",")[col] for r in metrics[1:] if r.split(",")[col]]
        assert (run["late_drop"] is None) == (len(evals) < 5)  # a 5-evaluation average
        steps = metrics[0].split(",").index("env_steps")
        reached = [int(r.split(",")[steps]) for r in metrics[1:]
                   if r.split(",")[col] and float(r.split(",")[col]) >= 0.9]
        assert run["reach_steps"] == (reached[0] if reached else None)
    (fail, fail_other) = doc["failures"]
    assert fail["episodes"] == 80
    assert fail["failures"] == 80 - split["success"]["k"]
    assert sum(fail["outcomes"].values()) == fail["failures"]
    md = (out / "report.md").read_text()
    assert md.startswith("# Two experiments\n")
    assert "## Selection and late-training drop" in md and "## Where the failures are" in md
    assert "| PPO [part_a + part_b] | 2 |" in md
    assert (out / "failures.png").stat().st_size > 5000
    assert "| `part_a/ppo-s0` |" in md and "| `other/ppo-s0` |" in md
    from PIL import Image

    for name in ("failures.png", "curves.png", "cells.png"):  # one resolution for all
        with Image.open(out / name) as im:
            assert round(im.info["dpi"][0]) == 130, name
    assert (out / "cells.png").stat().st_size > 5000 and "![SR per cell](cells.png)" in md


def test_report_against_the_optimal_reference(tiny_sweep, tmp_path, monkeypatch):
    plan = tiny_sweep["plan"]
    assert tiny_sweep["run"].returncode == 0
    monkeypatch.setenv("UAVFLOW_CACHE_DIR", str(tmp_path / "cache"))  # the reference's cache
    part = _part_of(plan.sweep_dir, tmp_path / "sw", "one", ["ppo-s0"])
    args = ("sweep", "report", part, "--out", tmp_path / "rep", "-n", 6, "--select-episodes",
            8, "-k", 2, "--no-figure", "--reference", "--json")
    r = uavflow(*args, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)
    (ref,) = doc["reference"]
    (cell,) = doc["cells"]
    assert ref["label"] == cell["label"] and ref["episodes"] == 6
    assert sum(ref["reference_classes"].values()) == 6
    assert sum(ref["failures_by_class"].values()) == 6 - cell["success"]["k"]
    assert ref["classes"]["feasible"] >= cell["success"]["k"]  # a success proves its episode
    assert ref["t_rl_over_t_upper"]["n"] <= cell["success"]["k"]
    pooled = doc["reference_pooled"]  # one trial: its own successes are the only proof
    assert pooled["trials"] == 1 and pooled["classes"] == ref["classes"]
    assert "## Against the optimal reference" in (tmp_path / "rep" / "report.md").read_text()
    assert list((tmp_path / "cache" / "reference").glob("*.npz"))  # computed once, cached
    again = uavflow(*args, timeout=240)  # the cached baselines and tests are reused
    assert again.returncode == 0, again.stderr[-2000:]
    assert json.loads(again.stdout)["cells"] == doc["cells"]


def test_the_paper_column_shows_what_the_spec_states():
    from uavflow.sweeps.report import Cell, main_table
    from uavflow.sweeps.report.sweep import _trial_cells

    rows = main_table([Cell("PPO", "ppo", [], paper=(75.6, 18.6)), Cell("PPO", "ppo", [])], [])
    assert rows[2] == "| PPO | 0 | - | not run | not run | 75.6 | 18.6 | | |"
    assert rows[3] == "| PPO | 0 | - | not run | not run | - | - | | |"  # none stated
    trial = {"id": "ppo-s0", "algo": "ppo", "overrides": {}, "flow": "builtin", "config": {}}
    doc = {"name": "x", "spec": {"paper": {"ppo": [75.6, 18.6]}}, "flows": [{"name": "builtin"}],
           "trials": [trial, {**trial, "id": "td3-s0", "algo": "td3"}]}
    cells, _ = _trial_cells([doc], [Path("x")])
    assert [c.paper for c in cells] == [(75.6, 18.6), None]


def test_published_numbers_are_checked_and_only_the_report_reads_them(flow, tmp_path):
    from uavflow.sweeps.spec import check_unchanged

    with pytest.raises(ConfigError, match="unknown algo 'sac'"):
        parse_spec({**spec_dict(flow), "paper": {"sac": [1, 2]}})
    with pytest.raises(ConfigError, match="percentages"):
        parse_spec({**spec_dict(flow), "paper": {"ppo": [175.6, 18.6]}})
    stored = plan_sweep(parse_spec(spec_dict(flow)), tmp_path).document()
    # Stating (or changing) the published numbers later does not stop the sweep going on.
    check_unchanged(stored, plan_sweep(parse_spec({**spec_dict(flow),
                                                   "paper": {"ppo": [75.6, 18.6]}}), tmp_path))


def test_report_of_something_that_is_not_a_sweep(tmp_path):
    r = uavflow("sweep", "report", tmp_path, "--sweeps-dir", tmp_path, timeout=120)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: ")
    assert "is not a sweep" in r.stderr


def test_the_example_specs_are_valid(flow):
    from uavflow.sweeps import load_spec

    root = Path(__file__).resolve().parents[1] / "examples" / "sweeps"
    smoke = load_spec(root / "smoke.yaml")
    assert [t.id for t in expand_trials(smoke, ["builtin"])] == ["ppo-s0", "ppo-s1"]
    paper = load_spec(root / "paper_table.yaml")
    trials = expand_trials(paper, ["builtin"])
    assert len(trials) == 9
    assert {t.algo: t.run_spec["training"]["total_steps"] for t in trials} == {
        "ppo-lstm": 8_000_000, "ppo": 8_000_000, "td3": 250_000}
    assert all("agent" not in t.run_spec and "env" not in t.run_spec for t in trials)
    # The paper-claim sweeps (issue 13) fly the paper's env preset; the ablation crosses it
    # with the motion sensors, 5 seeds per cell.
    ablation = expand_trials(load_spec(root / "memory_ablation.yaml"), ["builtin"])
    assert len(ablation) == 20
    assert {(t.algo, t.overrides["env.sensors.motion"]) for t in ablation} == {
        (a, m) for a in ("ppo-lstm", "ppo") for m in (False, True)}
    # B in parts that each fit a session: 3 agents x 5 seeds together, each seed once
    parts = ("ppo_lstm_a", "ppo_lstm_b", "ppo", "td3_a", "td3_b")
    tuned = [t for part in parts for t in expand_trials(
        load_spec(root / f"paper_task_tuned_{part}.yaml"), ["builtin"])]
    assert sorted((t.algo, t.seed) for t in tuned) == sorted(
        (a, s) for a in ("ppo-lstm", "ppo", "td3") for s in range(5))
    assert {t.algo: t.run_spec["training"]["total_steps"] for t in tuned} == {
        "ppo-lstm": 30_000_000, "ppo": 30_000_000, "td3": 2_000_000}
    authors = [t for part in ("ppo_lstm", "ppo", "td3") for t in expand_trials(
        load_spec(root / f"paper_task_authors_{part}.yaml"), ["builtin"])]
    assert len(authors) == 9 and all(t.run_spec["preset"] == "authors" for t in authors)
    # TD3 at 300k, not 2M: the change of plan of 2026-12-17 11:40 UTC (paper_claim_plan.md)
    assert {t.algo: t.run_spec["training"]["total_steps"] for t in authors} == {
        "ppo-lstm": 10_000_000, "ppo": 10_000_000, "td3": 300_000}
    decline = expand_trials(load_spec(root / "lstm_decline.yaml"), ["builtin"])
    assert len(decline) == 12 and {t.algo for t in decline} == {"ppo-lstm"}
    separate = expand_trials(load_spec(root / "lstm_decline_separate.yaml"), ["builtin"])
    assert [t.seed for t in separate] == [t.seed for t in decline[:3]]
    assert all(t.run_spec["agent"]["separate_value"] is True for t in separate)
    decline += separate
    for t in ablation + tuned + authors + decline:
        assert t.run_spec["env"]["preset"] == "paper"
    # Issue 15: the slice of the 3D flow in 2D, and 3D navigation, on generated record pairs
    slice3d = expand_trials(load_spec(root / "slice3d.yaml"), ["slice3d"])
    urban3d = expand_trials(load_spec(root / "urban3d.yaml"), ["urban3d"])
    assert len(slice3d) == len(urban3d) == 6
    assert all("env_kind" not in t.run_spec for t in slice3d)
    assert all(t.run_spec["env_kind"] == "urban3d" for t in urban3d)
    # Issue 31: the family-trained agents as paper_table's on one layout, but for the flow
    cities = load_spec(root / "unseen_cities.yaml")
    assert [(f.name, f.train) for f in cities.flows] == [("cities",
                                                         "families/unseen/family.json")]
    city_trials = expand_trials(cities, ["cities"])
    assert sorted((t.algo, t.seed) for t in city_trials) == sorted(
        (a, s) for a in ("ppo-lstm", "ppo") for s in range(3))
    assert all(t.run_spec["training"]["total_steps"] == 8_000_000 and "env" not in t.run_spec
               for t in city_trials)
    assert {t.algo: t.run_spec for t in city_trials if t.seed == 0} == {
        t.algo: t.run_spec for t in trials if t.seed == 0 and t.algo != "td3"}
    from uavflow.flow.family import read_spec, sample_layouts

    family = sample_layouts(read_spec(root.parent / "urban_family_unseen.yaml"))
    splits = [lay.split for lay in family]
    assert (splits.count("train"), splits.count("val"), splits.count("test")) == (24, 4, 9)
    assert family[-1].id == "paper"
    from uavflow.sweeps.tune import corners, load_tune_spec

    search = load_tune_spec(root / "tune_ppo.yaml")
    assert corners(search) == [{"agent.lr": 1e-4, "agent.epochs": 4, "agent.entropy_coef": 1e-4},
                               {"agent.lr": 3e-3, "agent.epochs": 12, "agent.entropy_coef": 1e-2}]


# -- uavflow tune ---------------------------------------------------------------------------------
def tune_dict(flow: Path, **changes) -> dict:
    spec = {"name": "toy", "algo": "ppo", "seed": 0,
            "flow": {"name": "synth", "train": str(flow)}, "steps": 4 * ITERATION,
            "trials": 4, "space": {"agent.lr": {"loguniform": [1e-7, 1e-2]}},
            "overrides": dict(TINY_AGENT),
            "training": {**TINY_TRAINING, "eval_episodes": 16, "eval_envs": 16,
                         "checkpoint_every": 2},
            "metric": "return", "asha": {"grace_steps": ITERATION, "reduction_factor": 2},
            "validation_episodes": 32}
    spec.update(changes)
    return spec


@pytest.mark.parametrize("change, message", [
    ({"space": {"agent.lr": {"normal": [0, 1]}}}, "give one of loguniform, uniform, int"),
    ({"space": {"agent.epochs": {"int": [1.5, 4]}}}, "int takes integer bounds"),
    ({"space": {"agent.lr": {"loguniform": [0, 1]}}}, "loguniform needs low > 0"),
    ({"space": {"agent.hidden": {"choice": [[64, 32]]}}}, "choices must be numbers"),
    ({"space": {"agent.epochs": {"int": [0, 4]}}}, "space at {'agent.epochs': 0}: invalid"),
    ({"metric": "crash_rate"}, "unknown metric 'crash_rate'"),
    ({"trails": 3}, "at trails: unknown key"),
])
def test_a_bad_tune_spec_is_one_line_and_writes_nothing(change, message, flow, tmp_path,
                                                         monkeypatch, capsys):
    spec = write_spec(tmp_path / "toy.json", tune_dict(flow, **change))
    code, out, err = run_cli(monkeypatch, capsys, "tune", spec, "--tunes-dir",
                             tmp_path / "tunes")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("error: ") and message in err, err
    assert not (tmp_path / "tunes").exists()


@pytest.mark.slow
def test_tune_prefers_a_sane_learning_rate_and_asha_stops_trials_early(flow, tmp_path):
    need_ray()
    from uavflow.runs import prepare, read_config_file

    spec = write_spec(tmp_path / "toy.json", tune_dict(flow))
    r = uavflow("tune", spec, "--tunes-dir", tmp_path / "tunes", "--num-cpus", 2, "--json",
                timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads(r.stdout)
    rows, best = doc["rows"], doc["best"]
    assert len(rows) == 4 and all(row["state"] != "error" for row in rows)
    assert any(row["state"] == "stopped early" for row in rows)
    lrs = [row["params"]["agent.lr"] for row in rows]
    assert best["params"]["agent.lr"] > min(lrs)
    scores = [row["score"] for row in rows if row["score"] is not None]
    assert best["val_score"] > min(scores)
    folder = tmp_path / "tunes" / "toy"
    config = read_config_file(folder / "best_config.json")  # what uavflow train --config takes
    prepared = prepare(config)
    assert prepared.config.agent.lr == best["params"]["agent.lr"]
    assert prepared.config.flow.path == str(flow.resolve())
    assert (folder / "trials.md").read_text().count("| ppo-t") == 4
    assert (folder / "trials.png").is_file()
    assert "separation" in json.loads((folder / "trials.json").read_text())
    seeds = {json.loads(p.read_text())["seed"] for p in folder.glob("*/eval/*.json")}
    assert seeds == {2_000_003}  # validation episodes only: never the test episodes
    # progress off a terminal: a line per trial state change, under the trials' folder names
    for row in rows:
        assert f"trial {row['trial']}: running" in r.stderr, r.stderr[-3000:]
        end = "finished" if row["state"] == "completed" else "stopped"
        assert f"trial {row['trial']}: {end}" in r.stderr, r.stderr[-3000:]


@pytest.mark.parametrize("knobs", [1, 18])
def test_tune_prints_its_knobs_in_the_table_only_while_they_fit(knobs, flow, tmp_path,
                                                                 monkeypatch, capsys):
    """The printed table of a wide search names trials.md for the knobs instead of squeezing
    18 columns into the terminal; a narrow one shows them."""
    import uavflow.sweeps.tune as tune_mod

    space = {f"agent.k{i}": {"choice": [1, 2]} for i in range(knobs)}
    spec = tune_mod.TuneSpec.model_validate({**tune_dict(flow), "space": space})
    row = {"trial": "ppo-tx", "state": "completed", "params": {k: 1 for k in space},
           "env_steps": 10, "score": 0.5, "val_score": 0.6}
    monkeypatch.setattr(tune_mod, "load_tune_spec", lambda path: spec)
    monkeypatch.setattr(tune_mod, "plan_tune", lambda s, d: tune_mod.TunePlan(
        s, tmp_path / "toy", None))
    monkeypatch.setattr(tune_mod, "run_tune", lambda plan, *a, **k: tune_mod.TuneOutcome(
        plan.tune_dir, [row], row, tmp_path / "toy" / "best_config.json"))
    monkeypatch.setenv("COLUMNS", "200")
    code, out, err = run_cli(monkeypatch, capsys, "tune", "spec.yaml")
    assert code == 0, err
    assert "ppo-tx" in out and "0.6" in out
    assert ("agent.k0" in out) == (knobs == 1)
    assert (f"every trial's 18 knobs: {tmp_path / 'toy' / 'trials.md'}" in err) == (knobs == 18)


def test_tune_separation_ranks_the_knob_that_splits_the_best_half_first(flow, tmp_path):
    """A knob whose value decides the validation score separates the halves completely (1),
    a knob drawn alike in both halves not at all (0); stopped trials are left out, and the
    search's record (markdown, JSON, figure) is written from the same rows."""
    from PIL import Image

    from uavflow.sweeps.tune import TuneSpec, separation, trials_markdown, write_trials

    spec = TuneSpec.model_validate(tune_dict(flow, space={
        "agent.lr": {"loguniform": [1e-5, 1e-2]},
        "agent.clip": {"choice": [0.1, 0.2]},
        "agent.epochs": {"int": [2, 10]}}))
    rows = []
    for i in range(8):  # lr decides the score; clip alternates within each half
        rows.append({"trial": f"t{i}", "state": "completed", "env_steps": spec.steps,
                     "params": {"agent.lr": 10.0 ** (-5 + 0.4 * i), "agent.clip": [0.1, 0.2][i % 2],
                                "agent.epochs": [2, 10, 10, 2, 2, 10, 10, 2][i]},
                     "score": 0.1 * i, "val_score": 0.1 * i})
    rows.append({"trial": "t8", "state": "stopped early", "env_steps": 1, "score": 0.99,
                 "val_score": None, "params": {"agent.lr": 1e-5, "agent.clip": 0.1,
                                               "agent.epochs": 2}})
    sep = {d["knob"]: d for d in separation(spec, rows)}
    assert next(iter(separation(spec, rows)))["knob"] == "agent.lr"
    assert sep["agent.lr"]["separation"] == 1.0 and sep["agent.lr"]["top_half"] == "higher"
    assert sep["agent.clip"]["separation"] == 0.0 and sep["agent.clip"]["top_half"] == "alike"
    assert sep["agent.epochs"]["separation"] == 0.0
    assert separation(spec, rows[:3]) == []  # under 4 trials that ran to the end
    text = trials_markdown(spec, rows, rows[7])
    assert "| agent.lr | 1.00 | " in text and "t7 **best**" in text
    assert sep["agent.lr"]["chance"] < 1.0 and sep["agent.clip"]["chance"] > 0.0
    assert "Needs at least 4 trials" in trials_markdown(spec, rows[:3], None)
    write_trials(tmp_path, spec, rows, rows[7])
    assert json.loads((tmp_path / "trials.json").read_text())["separation"][0]["knob"] == \
        "agent.lr"
    with Image.open(tmp_path / "trials.png") as im:
        assert im.size[0] > 500
