"""Run directories: create, train (with evaluation and checkpoints), resume, load a policy.

Layout of ``runs/<id>/`` (id = UTC time, algorithm, short hash; never reused)::

    config.json        the frozen RunConfig (flows by path or built-in name + content, env,
                       agent, training, seed)
    facts.json         command line, package versions, git commit, host, threads, sessions
    metrics.csv        one row per iteration; eval_* columns on evaluation iterations.
                       Deterministic: resumed and uninterrupted runs give identical files.
    eval/final.json    evaluation at the end when the last iteration was not an eval one
    timing.csv         wall-clock per iteration (kept apart because it is not deterministic)
    checkpoints/       last.pt, best.pt (best eval success rate, then return),
                       step_<env steps>.pt every ``checkpoint_every`` iterations
    tensorboard/       scalars, with ``training.tensorboard`` (the ``tensorboard`` extra)

``last.pt`` holds all state needed to resume bit-exactly: model, optimiser, normaliser,
every RNG, the rolling episode window and, for TD3, the replay buffer (interval checkpoints
are the same without the replay buffer).
Each iteration starts from a seeded env reset drawn from the agent's RNG, so no env state has
to be saved. ``best.pt`` holds the policy part only.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uavflow.agents import Agent, Policy, make_agent
from uavflow.agents.rollout import OUTCOME_NAMES, summarize
from uavflow.envs.config import EnvConfig
from uavflow.envs.config3d import EnvConfig3D
from uavflow.envs.factory import AnyFlow, make_env, open_any_flow
from uavflow.envs.layouts import FamilyFlow, is_manifest
from uavflow.errors import ConfigError, UavflowError
from uavflow.flights.runner import evaluate_policy
from uavflow.flow.identity import (
    builtin_of_path,
    content_parts,
    describe_changes,
    find_builtin,
    missing_builtin,
)
from uavflow.io import atomic_write_json, atomic_write_text, sha256_file
from uavflow.runs.checkpoint import load_checkpoint, save_checkpoint
from uavflow.runs.config import FlowRef, RunConfig, load_run_config

THREAD_CHOICE = (
    "torch.set_num_threads(training.threads), default 1: the networks are tiny (<= 256 wide); "
    "a second thread gains nothing for PPO and PPO+LSTM and 1.0-1.5x for TD3, and 1 is right "
    "whenever runs share the cores (measured in benchmarks/results/train_runs/)"
)
PACKAGES = ("uavflow", "torch", "numpy", "gymnasium", "pydantic", "numba", "xarray", "typer",
            "rich")


# -- configuration checks that must pass before a run directory exists ------------------------
def flow_ref(path: str | Path, split: str = "train", record: str = "train"
             ) -> tuple[FlowRef, AnyFlow]:
    """Open (and so validate) a flow file and reference it by its content: a built-in
    record (a file of the current flow cache) by its name, any other file by absolute path,
    a family manifest by its path, ``split`` and ``record`` (its layouts' digests)."""
    path = Path(path).expanduser().resolve()
    if not path.is_file():
        what = "family manifest" if is_manifest(path) else "flow file"
        raise ConfigError(f"{what} {path} does not exist")
    flow = open_any_flow(path, split, record)
    if isinstance(flow, FamilyFlow):
        return family_ref(flow), flow
    parts = content_parts(path)
    name = builtin_of_path(path)
    if name is not None:
        return FlowRef(builtin=name, content=parts), flow
    return FlowRef(path=str(path), content=parts), flow


def family_ref(flow: FamilyFlow) -> FlowRef:
    """The reference a run freezes of one split of a family."""
    return FlowRef(family=str(flow.path), split=flow.split, record=flow.record,
                   family_key=flow.family_key, content=dict(flow.digests))


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether two flow paths name one file."""
    return Path(a).expanduser().resolve() == Path(b).expanduser().resolve()


def locate_flow(ref: FlowRef, generate: bool = True) -> Path | None:
    """The file of ``ref`` here (a built-in record found in, or generated into, the current
    cache), None where there is none."""
    if ref.builtin is not None:
        return find_builtin(ref.builtin, generate=generate)
    path = Path(str(ref.family if ref.family is not None else ref.path))
    return path if path.is_file() else None


def checked_flow_path(ref: FlowRef, what: str = "the run's flow",
                      since: str = "the run started") -> Path:
    """The file of ``ref``, its content checked against the run's; a one-line
    :class:`ConfigError` that names what changed otherwise."""
    path = locate_flow(ref)
    if path is None:
        if ref.builtin is not None:
            raise ConfigError(f"{what} is missing: {missing_builtin(ref.builtin)}")
        if ref.family is not None:
            raise ConfigError(f"{what}'s family manifest {ref.family} is missing")
        raise ConfigError(f"{what} file {ref.path} is missing")
    if ref.content is None:
        if sha256_file(path) != ref.sha256:
            raise ConfigError(f"{what} ({ref.label}, {path}) changed since {since} "
                              f"(sha256 mismatch; the run predates content digests, so its "
                              f"record cannot be told apart from a rebuilt one)")
        return path
    now = (_family_parts(ref, path, what, since) if ref.family is not None
           else content_parts(path))
    if now != ref.content:
        raise ConfigError(f"{what} ({ref.label}, {path}) changed since {since}: "
                          f"{describe_changes(ref.content, now)}")
    return path


def _family_parts(ref: FlowRef, path: Path, what: str, since: str) -> dict[str, str]:
    """The record digests of the cities of ``ref``'s split in the manifest at ``path`` (its
    content, as a run froze it), refused where that split is as frozen but the family's
    other splits are not (the records themselves are checked as they are opened)."""
    from uavflow.flow.family import family_key, read_manifest

    family, _ = read_manifest(path)
    now = {lay.id: lay.digests[str(ref.record)] for lay in family.split(str(ref.split))}
    if now == ref.content and family_key(family) != ref.family_key:
        raise ConfigError(f"{what} ({ref.label}) changed since {since}: the family's other "
                          f"layouts or records differ (family key {family_key(family)}, the "
                          f"run's {ref.family_key})")
    return now


def open_ref(ref: FlowRef, what: str = "the run's flow", since: str = "the run started"
             ) -> AnyFlow:
    """The flow ``ref`` names, opened after :func:`checked_flow_path` checked it."""
    path = checked_flow_path(ref, what, since)
    if ref.family is not None:
        return FamilyFlow(path, str(ref.split), str(ref.record))
    return open_any_flow(path)


def family_test_flow(ref: FlowRef, split: str = "test", what: str = "the run's family"
                     ) -> FamilyFlow:
    """Another split (by default the test split, held-out records) of the family of a run's
    family reference ``ref``, refused where the manifest now describes another family."""
    return FamilyFlow(checked_flow_path(ref, what), split, "heldout")


def default_flow_refs() -> tuple[Path, Path]:
    """The built-in training and held-out flows."""
    try:
        from uavflow.flow.builtin import default_flow_path
    except ImportError:
        raise ConfigError("no --flow given and the built-in default flow is unavailable") from None
    return Path(default_flow_path("train")), Path(default_flow_path("heldout"))


@dataclass
class Prepared:
    """A resolved config plus its opened flows (so they are read once)."""

    config: RunConfig
    flow: AnyFlow
    eval_flow: AnyFlow


def freeze_flow_constants(config: RunConfig, flow: AnyFlow) -> RunConfig:
    """``config`` with what the env derives from the flow fixed from the training record:
    the urban envs' ``flow_speed`` (their speed caps are multiples of it), for training and
    evaluation alike, so that a held-out record never changes the UAV's dynamics."""
    if not isinstance(config.env, EnvConfig | EnvConfig3D):
        return config
    update = {}
    for name in ("env", "eval_env"):
        env = getattr(config, name)
        caps = (env.speed_cap, getattr(env, "vertical_speed_cap", env.speed_cap))
        if env.flow_speed is None and None in caps:
            update[name] = env.model_copy(update={"flow_speed": flow.v_ref})
    return config.model_copy(update=update) if update else config


def check(config: RunConfig, flow: AnyFlow, eval_flow: AnyFlow) -> Prepared:
    """Build env and agent once so that every mistake surfaces before any file is written."""
    if config.training.tensorboard:
        _summary_writer_class()
    try:
        env = make_env(flow, config.env, config.agent.num_envs)
        make_env(eval_flow, config.eval_env, 1)
        make_agent(config.agent, env, config.seed)
    except UavflowError:
        raise
    except ValueError as exc:
        raise ConfigError(f"invalid config: {exc}") from None
    return Prepared(config, flow, eval_flow)


def _summary_writer_class():
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        raise ConfigError("--tensorboard needs the tensorboard extra: "
                          "pip install 'uavflow[tensorboard]'") from None
    return SummaryWriter


# -- run directories -----------------------------------------------------------------------------
def new_run_id(config: RunConfig, now: datetime | None = None) -> str:
    now = now or datetime.now(UTC)
    salt = f"{config.model_dump_json()}|{time.time_ns()}|{os.getpid()}|{os.urandom(8).hex()}"
    digest = hashlib.sha256(salt.encode()).hexdigest()[:6]
    return f"{now:%Y%m%d-%H%M%S}-{config.algo}-{digest}"


def create_run_dir(prepared: Prepared, runs_dir: str | Path, argv: list[str] | None = None
                   ) -> Path:
    """Create ``runs_dir/<id>/`` with config.json and facts.json (before training starts)."""
    runs_dir = Path(runs_dir)
    runs_dir.mkdir(parents=True, exist_ok=True)
    for _ in range(100):
        run_dir = runs_dir / new_run_id(prepared.config)
        try:
            run_dir.mkdir()
            break
        except FileExistsError:
            continue
    else:  # pragma: no cover - 100 collisions of a random 24-bit hash in one second
        raise UavflowError(f"could not create a fresh run directory in {runs_dir}")
    (run_dir / "checkpoints").mkdir()
    atomic_write_text(run_dir / "config.json", prepared.config.model_dump_json(indent=2) + "\n")
    atomic_write_json(run_dir / "facts.json", {**collect_facts(prepared.config), "sessions": [
        session_facts(argv, "start")]})
    return run_dir


def git_commit(short: bool = False, ignore: tuple[str, ...] = ()) -> str | None:
    """The commit of the checkout uavflow's code runs from (wherever the command is run),
    ``+dirty`` when it has changes outside ``ignore`` (folders from the repository's top,
    whose changes are results, not code); None outside a git checkout."""
    here = Path(__file__).resolve().parent
    git = ["git", "-C", str(here)]
    try:
        out = subprocess.run([*git, "rev-parse", *(["--short"] if short else []), "HEAD"],
                             capture_output=True, text=True, timeout=5, check=True)
        spec = ["--", ":(top)", *(f":(top,exclude){d}" for d in ignore)] if ignore else []
        dirty = subprocess.run([*git, "status", "--porcelain", *spec], capture_output=True,
                               text=True, timeout=5).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def collect_facts(config: RunConfig) -> dict[str, Any]:
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = None
    return {
        "python": sys.version.split()[0], "platform": platform.platform(),
        "host": platform.node(), "cpu_count": os.cpu_count(), "packages": versions,
        "git_commit": git_commit(),
        "threads": {"torch_threads": config.training.threads,
                    "torch_interop_threads": torch.get_num_interop_threads(),
                    "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
                    "choice": THREAD_CHOICE},
    }


def session_facts(argv: list[str] | None, kind: str) -> dict[str, Any]:
    return {"kind": kind, "argv": list(sys.argv if argv is None else argv), "cwd": os.getcwd(),
            "time_utc": datetime.now(UTC).isoformat(timespec="seconds"), "pid": os.getpid()}


# -- training ------------------------------------------------------------------------------------
@dataclass
class TrainResult:
    run_dir: Path
    status: str  # "finished" | "interrupted" | "stopped"
    env_steps: int
    iteration: int
    last_eval: dict[str, float] | None


class _Interrupt:
    """First Ctrl-C: finish the iteration, checkpoint, stop. Second: abort at once."""

    def __init__(self) -> None:
        self.requested = False
        self._old: Any = None

    def __enter__(self) -> _Interrupt:
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


class Trainer:
    """Trains the agent of one run directory; writes metrics, evaluations and checkpoints."""

    def __init__(self, run_dir: str | Path, prepared: Prepared | None = None,
                 resume: bool = False, total_steps: int | None = None) -> None:
        self.run_dir = Path(run_dir)
        if prepared is None:
            config = load_run_config(self.run_dir / "config.json")
            flow = _open_checked(config.flow)
            eval_flow = flow if config.eval_flow == config.flow else _open_checked(config.eval_flow)
            prepared = Prepared(config, flow, eval_flow)
        self.config = prepared.config
        if total_steps is not None:
            self.config = self.config.model_copy(
                update={"training": self.config.training.model_copy(
                    update={"total_steps": total_steps})})
        cfg = self.config
        torch.set_num_threads(cfg.training.threads)
        self.env = make_env(prepared.flow, cfg.env, cfg.agent.num_envs)
        self.eval_env = make_env(prepared.eval_flow, cfg.eval_env,
                                 min(cfg.training.eval_envs, cfg.training.eval_episodes))
        self.agent: Agent = make_agent(cfg.agent, self.env, cfg.seed)
        self.agent.total_steps = cfg.training.total_steps
        self.best: tuple[float, float] | None = None
        self.rows: list[dict[str, Any]] = []
        self.timing: list[dict[str, Any]] = []
        self.last_eval: dict[str, float] | None = None
        if resume:
            self._resume()
        self.writer = None
        if cfg.training.tensorboard:
            self.writer = _summary_writer_class()(log_dir=str(self.run_dir / "tensorboard"))

    @property
    def ckpt_dir(self) -> Path:
        return self.run_dir / "checkpoints"

    def _resume(self) -> None:
        state = load_checkpoint(self.ckpt_dir / "last.pt")
        try:
            self.agent.load_state_dict(state["agent"])
            self.best = tuple(state["trainer"]["best"]) if state["trainer"]["best"] else None
            self.last_eval = state["trainer"]["last_eval"]
        except (KeyError, ValueError, RuntimeError, TypeError) as exc:
            raise ConfigError(f"checkpoint {self.ckpt_dir / 'last.pt'} does not fit this run "
                              f"({type(exc).__name__}: {exc})") from None
        self.rows = [r for r in _read_csv(self.run_dir / "metrics.csv")
                     if int(r["iteration"]) <= self.agent.iteration]
        if len(self.rows) != self.agent.iteration:
            raise ConfigError(f"{self.run_dir / 'metrics.csv'} is damaged: "
                              f"{len(self.rows)} rows for {self.agent.iteration} iterations")
        self.timing = [r for r in _read_csv(self.run_dir / "timing.csv")
                       if int(r["iteration"]) <= self.agent.iteration]

    def _eval_keys(self) -> list[str]:
        names = getattr(self.agent, "names", OUTCOME_NAMES)
        return [f"eval_{k}" for k in summarize([], names)]

    def evaluate(self) -> dict[str, float]:
        t = self.config.training
        stats = evaluate_policy(self.agent.policy(), self.eval_env, t.eval_episodes, t.eval_seed)
        return {f"eval_{k}": v for k, v in stats.items()}

    def checkpoint(self, name: str, policy_only: bool = False, replay: bool = True) -> Path:
        """Write ``checkpoints/<name>``; ``policy_only`` keeps what acting needs, and
        ``replay=False`` leaves out TD3's replay buffer (interval checkpoints: it can be
        100 MB; ``last.pt`` always has it)."""
        state = self.agent.state_dict()
        if policy_only or not replay:
            state.pop("replay", None)
        if policy_only:
            state.pop("optimizer", None)
        path = self.ckpt_dir / name
        save_checkpoint(path, {
            "algo": self.config.algo, "env_steps": self.agent.env_steps,
            "iteration": self.agent.iteration, "agent": state,
            "trainer": {"best": list(self.best) if self.best else None,
                        "last_eval": self.last_eval},
            "agent_config": self.config.agent.model_dump(mode="json"),
        })
        return path

    def run(self, on_iteration: Callable[[dict[str, Any]], None] | None = None,
            max_iterations: int | None = None) -> TrainResult:
        """Train to ``training.total_steps``; ``max_iterations`` stops earlier (for tests)."""
        cfg = self.config.training
        status = "finished"
        done_here = 0
        t_last = time.perf_counter()
        with _Interrupt() as interrupt:
            while self.agent.env_steps < cfg.total_steps:
                if max_iterations is not None and done_here >= max_iterations:
                    status = "stopped"
                    break
                metrics = self.agent.train_iteration()
                done_here += 1
                row = {**metrics, **dict.fromkeys(self._eval_keys(), "")}
                if self.agent.iteration % cfg.eval_every == 0:
                    ev = self.evaluate()
                    row.update(ev)
                    self.last_eval = ev
                    score = (ev["eval_success_rate"], ev["eval_return_mean"])
                    if self.best is None or score > self.best:
                        self.best = score
                        self.checkpoint("best.pt", policy_only=True)
                self.rows.append(row)
                now = time.perf_counter()
                timing = {"iteration": self.agent.iteration, "env_steps": self.agent.env_steps,
                          "seconds": now - t_last,
                          "steps_per_s": self.agent.steps_per_iteration / max(now - t_last, 1e-9)}
                t_last = now
                self.timing.append(timing)
                self._write_tables()
                if self.agent.iteration % cfg.checkpoint_every == 0:
                    self.checkpoint(f"step_{self.agent.env_steps:010d}.pt", replay=False)
                self.checkpoint("last.pt")
                if self.writer is not None:
                    for k, v in row.items():
                        if isinstance(v, int | float) and np.isfinite(v):
                            self.writer.add_scalar(k, v, self.agent.env_steps)
                    self.writer.add_scalar("steps_per_s", timing["steps_per_s"],
                                           self.agent.env_steps)
                if on_iteration is not None:
                    on_iteration({**row, **timing})
                if interrupt.requested:
                    status = "interrupted"
                    break
        if self.writer is not None:
            self.writer.close()
        if status == "finished" and self.rows and self.rows[-1]["eval_episodes"] == "":
            # A final evaluation outside metrics.csv, so that a run stopped and resumed later
            # keeps metrics identical to an uninterrupted one.
            self.last_eval = self.evaluate()
            atomic_write_json(self.run_dir / "eval" / "final.json",
                              {"env_steps": self.agent.env_steps, **self.last_eval})
        return TrainResult(self.run_dir, status, self.agent.env_steps, self.agent.iteration,
                           self.last_eval)

    def _write_tables(self) -> None:
        atomic_write_text(self.run_dir / "metrics.csv", _csv_text(self.rows))
        atomic_write_text(self.run_dir / "timing.csv", _csv_text(self.timing))


def _open_checked(ref: FlowRef) -> AnyFlow:
    return open_ref(ref)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _csv_text(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return ""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    keys = list(rows[0])
    writer.writerow(keys)
    for r in rows:
        writer.writerow([_fmt(r.get(k, "")) for k in keys])
    return buf.getvalue()


def _read_csv(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# -- the public entry points ------------------------------------------------------------------
def start_run(prepared: Prepared, runs_dir: str | Path = "runs", argv: list[str] | None = None
              ) -> Trainer:
    """Create a run directory for a checked config and return its trainer."""
    run_dir = create_run_dir(prepared, runs_dir, argv)
    return Trainer(run_dir, prepared)


def resume_run(run_dir: str | Path, total_steps: int | None = None,
               argv: list[str] | None = None) -> Trainer:
    """The trainer of an existing run, restored from ``checkpoints/last.pt``."""
    run_dir = Path(run_dir)
    if not (run_dir / "config.json").is_file():
        raise ConfigError(f"{run_dir} is not a run directory (no config.json)")
    trainer = Trainer(run_dir, resume=True, total_steps=total_steps)
    facts_path = run_dir / "facts.json"
    try:
        facts = json.loads(facts_path.read_text())
    except (OSError, json.JSONDecodeError):
        facts = {**collect_facts(trainer.config), "sessions": []}
    facts.setdefault("sessions", []).append(
        {**session_facts(argv, "resume"), "from_env_steps": trainer.agent.env_steps,
         "total_steps": trainer.config.training.total_steps})
    atomic_write_json(facts_path, facts)
    return trainer


def load_policy(run_dir: str | Path, checkpoint: str | Path = "best", seed: int = 0) -> Policy:
    """The policy of a run: ``checkpoint`` is "best", "last" or a checkpoint file path.

    The returned :class:`~uavflow.agents.Policy` normalises observations with the saved
    statistics and carries the LSTM state; no env or flow is needed.
    """
    from uavflow.agents import policy_from_state

    run_dir = Path(run_dir)
    config = load_run_config(run_dir / "config.json")
    if checkpoint in ("best", "last"):
        path = run_dir / "checkpoints" / f"{checkpoint}.pt"
        if checkpoint == "best" and not path.is_file():
            raise ConfigError(f"{run_dir} has no best checkpoint yet (no evaluation ran); "
                              f"use checkpoint='last'")
    else:
        path = Path(checkpoint)
    state = load_checkpoint(path)
    return policy_from_state(config.agent, state["agent"], seed=seed)
