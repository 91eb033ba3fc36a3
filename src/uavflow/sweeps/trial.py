"""One trial of a sweep: create, resume or skip its run directory, and train it.

Nothing here imports Ray: the Tune trainable (:mod:`uavflow.sweeps.ray_backend`) calls
:func:`run_trial` with a ``report`` callable. The run directory is an ordinary one, made by
the trainer of ``uavflow train`` (``create_run_dir`` + :class:`~uavflow.runs.Trainer`, which is
what :func:`uavflow.runs.start_run` does, under the trial's own name) and resumed with
:func:`uavflow.runs.resume_run`. Beside the run's files, ``sweep_facts.json`` records each
attempt (node, host, pid, steps it started from, how it ended) and whether the trial
finished; a finished trial is never trained again.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from uavflow.errors import ConfigError, UavflowError
from uavflow.io import atomic_write_json

FACTS = "sweep_facts.json"
#: Metrics every report carries (the latest evaluation's where the iteration had none).
EVAL_KEYS = ("eval_success_rate", "eval_crash_rate", "eval_return_mean")


def read_facts(run_dir: Path) -> dict[str, Any]:
    """``sweep_facts.json`` of a trial's run directory ({} when absent or unreadable)."""
    try:
        doc = json.loads((run_dir / FACTS).read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    return doc if isinstance(doc, dict) else {}


def is_finished(run_dir: Path) -> bool:
    """The trial trained to its total steps in an earlier attempt (``sweep_facts.json``)."""
    facts = read_facts(run_dir)
    return bool(facts.get("finished")) and (run_dir / "config.json").is_file()


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _create(run_dir: Path, prepared: Any, argv: list[str]) -> None:
    """Make ``run_dir`` whole or not at all: the trainer's ``create_run_dir`` in a staging
    folder beside it (config.json, facts.json, checkpoints/), then one rename."""
    from uavflow.runs.trainer import create_run_dir

    staging = run_dir.parent / f".staging-{run_dir.name}-{os.getpid()}-{time.time_ns()}"
    try:
        made = create_run_dir(prepared, staging, argv)
        try:
            made.rename(run_dir)
        except OSError:
            if not (run_dir / "config.json").is_file():
                raise
            # Another attempt of this trial got there first: use its directory.
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _same_config(run_dir: Path, config: Any, trial_id: str) -> None:
    from uavflow.runs.config import load_run_config

    have = load_run_config(run_dir / "config.json").model_dump(mode="json")
    want = config.model_dump(mode="json")
    have.pop("uavflow_version", None)
    want.pop("uavflow_version", None)
    if have != want:
        from uavflow.sweeps.spec import differences

        raise ConfigError(f"trial {trial_id}: {run_dir} holds a run of another config "
                          f"({'; '.join(differences(have, want)[:3])})")


def run_trial(trial_id: str, run_dir: str | Path, prepare: Callable[[], Any],
              report: Callable[[dict[str, Any]], None], where: dict[str, Any] | None = None,
              argv: list[str] | None = None) -> dict[str, Any]:
    """Train one trial to its total steps and return its last report.

    ``prepare()`` returns the trial's checked :class:`uavflow.runs.Prepared` (called only
    when the run directory has to be made, or to check an existing one). ``report(metrics)``
    is called on every evaluation iteration and once at the end; ``where`` (node id, ip)
    goes into the attempt's record.
    """
    from uavflow.runs.trainer import Trainer, resume_run

    run_dir = Path(run_dir)
    argv = list(argv or ["uavflow", "sweep", "run"])
    facts = read_facts(run_dir) if run_dir.is_dir() else {}
    base = {"trial": trial_id, "env_steps": 0, "iteration": 0}
    if facts.get("finished"):
        return {**base, **facts.get("final", {}), "status": "skipped"}
    if (run_dir / "checkpoints" / "last.pt").is_file():
        trainer = resume_run(run_dir, argv=argv)
        kind = "resume"
    else:
        prepared = prepare()
        if (run_dir / "config.json").is_file():  # made, but no iteration completed
            _same_config(run_dir, prepared.config, trial_id)
            kind = "restart"
        else:
            _create(run_dir, prepared, argv)
            kind = "start"
        trainer = Trainer(run_dir, prepared)
    attempt = {"kind": kind, "started_utc": _now(), "host": platform.node(), "pid": os.getpid(),
               **(where or {}), "from_env_steps": trainer.agent.env_steps}
    facts = {"trial": trial_id, "finished": False, **facts, "node": where or {}}
    facts.setdefault("attempts", []).append(attempt)
    atomic_write_json(run_dir / FACTS, facts)

    total = trainer.config.training.total_steps
    latest: dict[str, Any] = dict.fromkeys(EVAL_KEYS, None)
    window = {"steps": 0, "seconds": 0.0, "rate": None}

    def on_iteration(row: dict[str, Any]) -> None:
        window["steps"] += trainer.agent.steps_per_iteration
        window["seconds"] += float(row["seconds"])
        if row.get("eval_episodes") in ("", None):
            return
        latest.update({k: float(row[k]) for k in EVAL_KEYS})
        report(_metrics(trial_id, row["env_steps"], row["iteration"], total, window, latest,
                        "running"))
        window.update(steps=0, seconds=0.0)

    try:
        result = trainer.run(on_iteration=on_iteration)
    except UavflowError as exc:
        attempt.update(ended_utc=_now(), status="error", error=str(exc))
        atomic_write_json(run_dir / FACTS, facts)
        raise
    if result.last_eval:
        latest.update({k: float(result.last_eval[k]) for k in EVAL_KEYS})
    finished = result.status == "finished"
    final = _metrics(trial_id, result.env_steps, result.iteration, total, window, latest,
                     "finished" if finished else result.status)
    attempt.update(ended_utc=_now(), status=result.status, env_steps=result.env_steps)
    facts.update(finished=finished, final=final)
    atomic_write_json(run_dir / FACTS, facts)
    report(final)
    return final


def _metrics(trial_id: str, env_steps: Any, iteration: Any, total: int,
             window: dict[str, Any], latest: dict[str, Any], status: str) -> dict[str, Any]:
    """A report: steps/s over the iterations since the last one (else the last known)."""
    if window["seconds"] > 0:
        window["rate"] = window["steps"] / window["seconds"]
    sps = window["rate"]
    return {"trial": trial_id, "env_steps": int(env_steps), "iteration": int(iteration),
            "total_steps": total, "steps_per_s": sps, **latest, "status": status}
