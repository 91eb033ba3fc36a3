"""Evaluate a run or a baseline, and write/read the results.

A result ``<name>`` is three files in one folder (``runs/<id>/eval/`` for a run):

- ``<name>.json``: what was evaluated (pilot, checkpoint, flow path, sha256, content digest
  and built-in name, env config, seed, episodes, sub-envs) and the summary (outcome rates
  with Wilson 95% intervals, mean return, time/path/energy of the successful flights, mean
  of each reward term);
- ``<name>.episodes.csv``: one row per episode (draws, outcome, return, statistics, terms);
- ``<name>.trajectories.npz``: padded per-step arrays (position, heading, flow time,
  actions, rewards; the policy's action mean and std where it has them).
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from uavflow._version import __version__
from uavflow.envs.config import EnvConfig
from uavflow.envs.factory import make_env, open_any_flow
from uavflow.envs.layouts import FamilyFlow, is_manifest
from uavflow.errors import UavflowError
from uavflow.evaluate.baselines import BASELINES, make_baseline
from uavflow.flights.pilots import LearnedPilot, Pilot
from uavflow.flights.runner import EvalResult, run_episodes
from uavflow.flow.dataset import FlowField, open_flow
from uavflow.flow.identity import builtin_of_path, content_digest, content_parts
from uavflow.io import atomic_path, atomic_write_json, atomic_write_text, sha256_file

DEFAULT_EPISODES = 1000
#: Sub-envs of the evaluation env. With the seed it fixes the episodes (see the runner), so
#: it is a constant by default and recorded in every result. Episode e is the draw
#: (stream seed + e % num_envs, episode e // num_envs) whatever the episode count.
DEFAULT_ENVS = 100


@dataclass(frozen=True)
class RunInfo:
    """What evaluation needs from a run directory."""

    path: Path
    config: Any  # uavflow.runs.RunConfig

    @property
    def run_id(self) -> str:
        return self.path.name


def open_run(run_dir: str | os.PathLike[str]) -> RunInfo:
    """A run directory, checked: a clear :class:`UavflowError` when it is not one."""
    from uavflow.runs import load_run_config

    path = Path(run_dir)
    if not path.is_dir():
        raise UavflowError(f"{path} is not a run directory (no such directory)")
    if not (path / "config.json").is_file():
        raise UavflowError(f"{path} is not a run directory (no config.json)")
    return RunInfo(path, load_run_config(path / "config.json"))


def checkpoint_path(run: RunInfo, checkpoint: str | os.PathLike[str]) -> Path:
    """``best``, ``last``, ``step_<n>`` or a file path -> an existing checkpoint file."""
    text = str(checkpoint)
    path = Path(text)
    if not path.suffix and os.sep not in text:
        path = run.path / "checkpoints" / f"{text}.pt"
    if not path.is_file():
        found = sorted(p.stem for p in (run.path / "checkpoints").glob("*.pt"))
        raise UavflowError(f"run {run.run_id} has no checkpoint {text!r} ({path} is missing; "
                           f"available: {', '.join(found) or 'none'})")
    return path


def step_checkpoints(run: RunInfo) -> list[Path]:
    """The run's periodic checkpoints ``step_<env steps>.pt``, oldest first."""
    return sorted((run.path / "checkpoints").glob("step_*.pt"))


def _same_geometry(a: Any, b: Any) -> str | None:
    """Why two flows (2D or 3D) do not share a geometry (domain, buildings), or None."""
    if type(a) is not type(b):
        return f"a {len(a.bounds) // 2}D vs a {len(b.bounds) // 2}D record"
    if not np.allclose(a.bounds, b.bounds, atol=1e-9):
        return f"domain {a.bounds} vs {b.bounds}"
    if a.obstacles.shape != b.obstacles.shape or not np.allclose(a.obstacles, b.obstacles,
                                                                   atol=1e-9):
        return f"buildings {a.obstacles.tolist()} vs {b.obstacles.tolist()}"
    ca, cb = (getattr(f, "circles", np.zeros((0, 3))) for f in (a, b))
    if ca.shape != cb.shape or not np.allclose(ca, cb, atol=1e-9):
        return "circular obstacles differ"
    return None


def _flow_for_run(run: RunInfo, flow: str | os.PathLike[str] | None,
                  split: str | None = None) -> Any:
    """The flow to fly a run's policy on (2D or 3D, as the run's): by default the run's
    evaluation record, or for a run trained on a city family that family's ``split`` (by
    default its test layouts, held-out records); else the file ``flow``, a record of the
    run's geometry or a family manifest (its ``split``, by default the test layouts)."""
    from uavflow.runs.trainer import family_test_flow, locate_flow, open_ref

    cfg = run.config
    if flow is None and split is not None and cfg.eval_flow.family is None:
        raise UavflowError(f"run {run.run_id} was not trained on a city family, so it has no "
                           f"{split} split; pass a family with --flow")
    if flow is None:  # the run's evaluation record: the held-out one for built-in runs
        try:
            if cfg.eval_flow.family is not None:
                return family_test_flow(cfg.eval_flow, split or "test",
                                        "the run's evaluation family")
            return open_ref(cfg.eval_flow, "the run's evaluation flow")
        except UavflowError as exc:
            raise UavflowError(f"{exc}; pass --flow") from None
    path = _existing(flow)
    if is_manifest(path):
        return FamilyFlow(path, split or "test", "heldout")
    if split is not None:
        raise UavflowError(f"--split {split} applies to a city family; {path} is a record")
    field = open_any_flow(path)
    train_path = locate_flow(cfg.flow, generate=False)
    if cfg.flow.family is None and train_path is not None:  # a family has many geometries
        why = _same_geometry(field, open_any_flow(train_path))
        if why:
            raise UavflowError(f"flow {flow} does not have the geometry of run {run.run_id}'s "
                               f"training flow ({why})")
    return field


def result_flow_path(flow: dict[str, Any]) -> Path:
    """The file, here, of the record an evaluation result flew (its ``flow`` section): the
    file at its path, else the built-in record of its name, found or regenerated in the
    current cache; refused in one line when the record there is not the one flown."""
    from uavflow.flow.identity import builtin_name, file_key, find_builtin, record_key

    if flow.get("family"):
        raise UavflowError(f"this result flew the {flow['split']} cities of family "
                           f"{flow['family']}, not one record (the optimal reference and its "
                           "figures plan on one record's flow)")
    path = Path(flow["path"]) if flow.get("path") else None
    name = flow.get("builtin") or (builtin_name(path) if path is not None else None)
    want = record_key(flow.get("digest"), flow.get("sha256"))
    candidates = [path] if path is not None and path.is_file() else []
    if name is not None and not candidates:
        found = find_builtin(name)
        candidates = [found] if found is not None else []
    if not candidates:
        raise UavflowError(f"the flow of this result ({name or path}) is missing here")
    here = candidates[0]
    if want is not None and file_key(here, want) != want:
        raise UavflowError(f"the flow file {here} is not the record this result flew "
                           f"(content {want} expected)")
    return here


def _existing(path: str | os.PathLike[str]) -> Path:
    p = Path(path)
    if not p.is_file():
        what = "family manifest" if is_manifest(p) else "flow file"
        raise UavflowError(f"{what} {p} does not exist")
    return p


def _family_meta(flow: FamilyFlow) -> dict[str, Any]:
    """The ``flow`` section of a result that flew one split of a city family: the manifest,
    the split and record, each layout's record digest, their digest and the family's key."""
    return {"path": str(flow.path), "family": str(flow.path), "family_name": flow.name,
            "split": flow.split, "record": flow.record, "family_key": flow.family_key,
            "layouts": dict(flow.digests), "digest": content_digest(dict(flow.digests)),
            "sha256": sha256_file(flow.path), "builtin": None, "title": flow.attrs["title"]}


def _meta(flow: Any, env_config: Any, seed: int, episodes: int, num_envs: int
          ) -> dict[str, Any]:
    path = flow.path
    if isinstance(flow, FamilyFlow):
        section = _family_meta(flow)
    else:
        section = {"path": str(path) if path else None,
                   "sha256": sha256_file(path) if path else None,
                   "digest": content_digest(content_parts(path)) if path else None,
                   "builtin": builtin_of_path(path) if path else None,
                   "title": flow.attrs.get("title")}
    return {
        # The file flown here, its bytes' sha256, and what the record is: its content digest
        # and, for a built-in record, its name (the same on every machine).
        "flow": section,
        "env": env_config.model_dump(mode="json"),
        # num_envs (with the seed) defines the episode set; fewer episodes than num_envs run
        # on fewer sub-envs, which flies the same episodes (each sub-env's first).
        "seed": seed, "episodes": episodes, "num_envs": num_envs,
        "sub_envs": min(num_envs, episodes),
    }


#: The run's two records an evaluation can fly instead of a ``--flow`` file.
RECORDS = ("train", "heldout")


def protocol(record: str | None, start_frame: int | None) -> dict[str, Any] | None:
    """The label of an evaluation that departs from the standard test (the run's held-out
    record, start frames as its eval env draws them): which record, which start frame; None
    for the standard test. Checked: a one-line :class:`UavflowError` for a bad value."""
    if record is not None and record not in RECORDS:
        raise UavflowError(f"unknown record {record!r}; known: {', '.join(RECORDS)}")
    if start_frame is not None and start_frame < 0:
        raise UavflowError(f"start frame {start_frame} is negative")
    if record in (None, "heldout") and start_frame is None:
        return None
    record = record or "heldout"
    where = "training" if record == "train" else "held-out"
    frames = "drawn start frames" if start_frame is None else f"start frame {start_frame}"
    return {"record": record, "start_frame": start_frame,
            "label": f"{where} record, {frames}: not the standard held-out test"}


def _protocol_setting(run: RunInfo, label: dict[str, Any]) -> tuple[Any, Any]:
    """The flow record and eval env config an evaluation labelled ``label`` flies: the run's
    own eval env with only its start frames fixed, on the record the label names."""
    from uavflow.runs.trainer import open_ref

    cfg = run.config
    env_config = cfg.eval_env
    if label["record"] == "train":
        field = open_ref(cfg.flow, "the run's training flow")
    else:
        field = _flow_for_run(run, None)
    n = label["start_frame"]
    if n is not None:
        if "start_frames" not in type(env_config).model_fields:
            raise UavflowError(f"run {run.run_id}'s env ({cfg.env_kind}) has no start frames")
        env_config = env_config.model_copy(update={"start_frames": (n, n + 1)})
    return field, env_config


def evaluate_run(run_dir: str | os.PathLike[str], checkpoint: str | os.PathLike[str] = "best",
                 flow: str | os.PathLike[str] | None = None, episodes: int = DEFAULT_EPISODES,
                 seed: int = 0, stochastic: bool = False, num_envs: int = DEFAULT_ENVS,
                 record: str | None = None, start_frame: int | None = None,
                 split: str | None = None) -> EvalResult:
    """Fly ``episodes`` episodes with a run's policy on the run's evaluation env config, by
    default on its evaluation (held-out) flow record, or, for a run trained on a city
    family, on the family's test layouts (held-out records).

    ``flow`` flies another record of the run's geometry, or a family manifest's ``split``
    (by default its test layouts); ``split`` alone flies that split of the run's own family
    (checkpoint selection flies ``val``). ``record`` (``train`` or ``heldout``) flies that
    one of the run's records instead, and ``start_frame`` starts every episode at that frame
    (the eval env's ``start_frames`` become ``(N, N + 1)``); the result is then labelled
    (``meta["protocol"]``, see :func:`protocol`). Nothing else of the task changes."""
    from uavflow.runs import load_policy

    run = open_run(run_dir)
    label = protocol(record, start_frame)
    if flow is not None and (record, start_frame) != (None, None):
        raise UavflowError("a record and a start frame apply to the run's own records, not "
                           "to a flow file: give one or the other")
    if split is not None and (record, start_frame) != (None, None):
        raise UavflowError("a split names a family's layouts for the standard test; a record "
                           "or a start frame departs from it: give one or the other")
    ckpt = checkpoint_path(run, checkpoint)
    if label is None:
        field, env_config = _flow_for_run(run, flow, split), run.config.eval_env
    else:
        field, env_config = _protocol_setting(run, label)
    policy = load_policy(run.path, ckpt, seed=seed)
    n = min(num_envs, episodes)
    try:
        env = make_env(field, env_config, n)
    except UavflowError as exc:
        if label is None or label["start_frame"] is None:
            raise
        raise UavflowError(f"start frame {label['start_frame']} on the run's "
                           f"{label['record']} record: {exc}") from None
    pilot = LearnedPilot(policy, deterministic=not stochastic, name=run.config.algo)
    result = run_episodes(env, pilot, episodes, seed)
    result.meta.update(_meta(field, env_config, seed, episodes, num_envs))
    if label is not None:
        result.meta["protocol"] = label
    result.meta["pilot"] = {"kind": "policy", "algo": run.config.algo, "run": run.run_id,
                            "run_dir": str(run.path.resolve()), "checkpoint": ckpt.stem,
                            "checkpoint_path": str(ckpt.resolve()),
                            "deterministic": not stochastic,
                            "trained_on": trained_on(run.config)}
    _scale_policy_stats(result, env)
    return result


def trained_on(config: Any) -> dict[str, Any]:
    """Which records a run was trained and is evaluated on (built-in name or path), and the
    identity of its evaluation record."""
    def name(ref: Any) -> str:
        if ref.family is not None:
            return f"{ref.family} ({ref.split})"
        return str(ref.builtin or ref.path)

    out = {"flow": name(config.flow), "eval_flow": name(config.eval_flow),
           "eval_key": config.eval_flow.key}
    if config.eval_flow.family is not None:  # its standard test: the family's test split
        out["family_key"] = config.eval_flow.family_key
    return out


def flew_own_record(doc: dict[str, Any]) -> bool:
    """Whether a run's evaluation result flew the run's own evaluation record (True for
    results without the facts to tell)."""
    from uavflow.flow.identity import record_key

    trained = doc.get("pilot", {}).get("trained_on", {})
    key = trained.get("eval_key")
    flow = doc.get("flow", {})
    if trained.get("family_key") is not None or flow.get("family") is not None:
        # a family run's own test: its family's test layouts on their held-out records
        return (trained.get("family_key") == flow.get("family_key")
                and (flow.get("split"), flow.get("record")) == ("test", "heldout"))
    if key is None:
        return True
    if key.startswith("sha256:"):
        return key == f"sha256:{flow.get('sha256')}"
    return key == record_key(flow.get("digest"), flow.get("sha256"))


def _scale_policy_stats(result: EvalResult, env: Any) -> None:
    """Mean and std of the actions from the policy's unit box to env units."""
    traj = result.trajectories
    if "mean" not in traj:
        return
    low, high = env.single_action_space.low, env.single_action_space.high
    traj["mean"] = low + 0.5 * (traj["mean"] + 1.0) * (high - low)
    traj["std"] = traj["std"] * 0.5 * (high - low)


def baseline_env_config(preset: str = "default", sets: list[str] | None = None) -> EnvConfig:
    """An env config from a preset plus ``key.sub=value`` overrides (values parsed as JSON)."""
    from uavflow.runs import apply_sets

    overrides = apply_sets({}, list(sets or []))
    return EnvConfig.preset(preset, **overrides)


#: ``make_pilot(flow, env_config, env, episodes, seed, num_envs)``: the pilot to fly.
PilotFactory = Callable[[FlowField, EnvConfig, Any, int, int, int], Pilot]


def evaluate_baseline(name: str, flow: str | os.PathLike[str] | FlowField | None = None,
                      env_config: EnvConfig | None = None, episodes: int = DEFAULT_EPISODES,
                      seed: int = 0, num_envs: int = DEFAULT_ENVS,
                      run_dir: str | os.PathLike[str] | None = None,
                      split: str | None = None) -> EvalResult:
    """Fly a baseline (``straight`` or ``planner``), as :func:`evaluate_pilot` flies one.
    (The optimal reference's controls: :func:`uavflow.reference.episodes.evaluate_optimal`.)"""
    if name not in BASELINES:
        raise UavflowError(f"unknown policy {name!r}; baselines: {', '.join(BASELINES)}")
    return evaluate_pilot(name, lambda field, cfg, env, *_: make_baseline(name, env), flow,
                          env_config, episodes, seed, num_envs, run_dir, split)


def evaluate_pilot(name: str, make_pilot: PilotFactory,
                   flow: str | os.PathLike[str] | FlowField | None = None,
                   env_config: EnvConfig | None = None, episodes: int = DEFAULT_EPISODES,
                   seed: int = 0, num_envs: int = DEFAULT_ENVS,
                   run_dir: str | os.PathLike[str] | None = None,
                   split: str | None = None) -> EvalResult:
    """Fly the pilot ``make_pilot`` builds, one that needs no trained policy (recorded as
    baseline ``name``). With ``run_dir``, on that run's evaluation env and flow (paired with
    the run's own evaluations); else on ``flow`` (default: the built-in held-out record; a
    family manifest flies its ``split``, by default the test layouts, held-out records)
    with ``env_config`` (default: the ``default`` preset; on the built-in held-out record
    its ``flow_speed`` is the built-in training record's, as in a run trained there, and on
    a family that of the family's training layouts)."""
    run = None
    if run_dir is not None:
        run = open_run(run_dir)
        field = _flow_for_run(run, flow if not isinstance(flow, FlowField) else None, split)
        env_config = run.config.eval_env
    else:
        from uavflow.flow.builtin import default_flow_path, default_flow_paths

        path = None if flow is None or isinstance(flow, FlowField) else _existing(flow)
        if isinstance(flow, FlowField):
            field = flow
        elif path is not None and is_manifest(path):
            field = FamilyFlow(path, split or "test", "heldout")
        elif split is not None:
            raise UavflowError(f"--split {split} applies to a city family's manifest")
        elif path is None:
            field = open_flow(default_flow_path("heldout"))
        else:
            field = open_flow(path)
        env_config = env_config or EnvConfig.preset("default")
        if isinstance(field, FamilyFlow) and env_config.flow_speed is None:
            # As a run trained on the family flies here: its caps from the training layouts.
            train = FamilyFlow(field.path, "train", "train")
            env_config = env_config.model_copy(update={"flow_speed": train.v_ref})
        builtin = default_flow_paths()["heldout"].resolve()
        if (env_config.flow_speed is None and field.path is not None
                and Path(field.path).resolve() == builtin):
            # As a run trained on the built-in record flies here: its cap is frozen from the
            # built-in training record.
            train = open_flow(default_flow_path("train"))
            env_config = env_config.model_copy(update={"flow_speed": train.v_ref})
    n = min(num_envs, episodes)
    env = make_env(field, env_config, n)
    pilot = make_pilot(field, env_config, env, episodes, seed, num_envs)
    result = run_episodes(env, pilot, episodes, seed)
    result.meta.update(_meta(field, env_config, seed, episodes, num_envs))
    result.meta["pilot"] = {"kind": "baseline", "name": name,
                            "run": run.run_id if run else None,
                            "speed": pilot.speed, "deterministic": True}
    return result


def default_name(result: EvalResult) -> str:
    """``<checkpoint or baseline>-<flow file stem>-s<seed>[-stochastic][-<record>[-f<N>]]``
    (the last part for an evaluation labelled with :func:`protocol`)."""
    p = result.meta["pilot"]
    who = p["checkpoint"] if p["kind"] == "policy" else p["name"]
    flow = result.meta["flow"]
    if flow.get("family"):
        stem = f"{flow['family_name']}-{flow['split']}"
    else:
        stem = Path(flow["path"]).stem if flow["path"] else "flow"
    tail = "" if p.get("deterministic", True) else "-stochastic"
    label = result.meta.get("protocol")
    if label is not None:  # never the standard test's name
        frame = label["start_frame"]
        tail += f"-{label['record']}" + ("" if frame is None else f"-f{frame}")
    return f"{who}-{stem}-s{result.meta['seed']}{tail}"


def write_result(result: EvalResult, out_dir: str | os.PathLike[str], name: str | None = None
                 ) -> dict[str, Path]:
    """Write the JSON summary, the per-episode CSV and the trajectories; return their paths."""
    out = Path(out_dir)
    name = name or default_name(result)
    paths = {"json": out / f"{name}.json", "episodes": out / f"{name}.episodes.csv",
             "trajectories": out / f"{name}.trajectories.npz"}
    atomic_write_text(paths["episodes"], table_csv(result.table))
    with atomic_path(paths["trajectories"], suffix=".npz") as tmp:
        np.savez_compressed(tmp, **result.trajectories,
                            outcome=result.table["outcome"].astype("U16"),
                            start_frame=result.table["start_frame"],
                            **({"layout": result.table["layout"]} if "layout" in result.table
                               else {}),
                            target=np.stack([result.table[k] for k in
                                             ("target_x", "target_y", "target_z")
                                             if k in result.table], axis=1))
    doc = {"name": name, **result.meta, "summary": result.summary,
           "files": {k: p.name for k, p in paths.items() if k != "json"},
           "uavflow_version": __version__,
           "created": datetime.now(UTC).isoformat(timespec="seconds")}
    atomic_write_json(paths["json"], doc)
    return paths


def table_csv(table: dict[str, np.ndarray]) -> str:
    """The per-episode table as CSV text (floats with full precision)."""
    keys = list(table)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(keys)
    cols = [np.asarray(table[k]) for k in keys]
    for i in range(len(cols[0])):
        writer.writerow([repr(float(c[i])) if c.dtype.kind == "f" else str(c[i]) for c in cols])
    return buf.getvalue()


def load_result(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A result's JSON document (``<name>.json``)."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise UavflowError(f"evaluation result {path} does not exist") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise UavflowError(f"evaluation result {path} is damaged: {exc}") from None


def load_trajectories(json_path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """The trajectory arrays that belong to the result ``json_path``."""
    json_path = Path(json_path)
    doc = load_result(json_path)
    npz = json_path.parent / doc["files"]["trajectories"]
    try:
        with np.load(npz) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise UavflowError(f"trajectories {npz} are missing or damaged: {exc}") from None


def latest_result(eval_dir: str | os.PathLike[str]) -> Path | None:
    """The most recently written result JSON in a folder, if any."""
    found = sorted(Path(eval_dir).glob("*.json"), key=lambda p: p.stat().st_mtime_ns)
    return found[-1] if found else None


__all__ = [
    "DEFAULT_ENVS",
    "DEFAULT_EPISODES",
    "RECORDS",
    "RunInfo",
    "baseline_env_config",
    "checkpoint_path",
    "default_name",
    "evaluate_baseline",
    "evaluate_pilot",
    "evaluate_run",
    "latest_result",
    "load_result",
    "load_trajectories",
    "open_run",
    "protocol",
    "step_checkpoints",
    "table_csv",
    "write_result",
]
