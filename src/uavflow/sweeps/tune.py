"""``uavflow tune``: hyperparameter search on Ray Tune with Optuna's TPE and ASHA.

A tune spec (YAML or JSON)::

    name: lr-search            # <tunes-dir>/lr-search/
    algo: ppo
    seed: 0
    flow: builtin              # or a path, or {train, eval}
    steps: 200000              # env steps of a trial that is never stopped (ASHA's max_t)
    trials: 16                 # trials sampled
    space:                     # searched --set keys
      agent.lr: {loguniform: [1.0e-5, 1.0e-2]}
      agent.epochs: {int: [2, 10]}            # inclusive
      agent.entropy_coef: {uniform: [0.0, 0.01]}
      agent.skip: {choice: [false, true]}
    overrides: {agent.num_envs: 64}            # fixed --set keys
    training: {eval_every: 5}                  # the run's training.* keys
    metric: success_rate       # or return: what TPE and ASHA maximise
    asha: {grace_steps: 20000, reduction_factor: 3}
    validation_episodes: 500
    resources: {cpus: 1, torch_threads: 1}

Every trial is an ordinary run directory. TPE (Tune's ``OptunaSearch``, seeded) proposes the
configs and ASHA stops the weak trials early, both on the score each trial reports at its
periodic evaluations (training-time evaluation episodes, seed 1000003). A trial that runs to
``steps`` then flies ``validation_episodes`` validation episodes (seed 2000003) with its last
checkpoint; the best of those is the answer, written as ``best_config.json`` for
``uavflow train --config``. The test episodes of ``uavflow eval`` (seed 0) are never flown.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import Field, field_validator, model_validator

from uavflow.errors import ConfigError, UavflowError
from uavflow.io import atomic_write_json, atomic_write_text
from uavflow.sweeps.spec import (
    ALGOS,
    RESERVED,
    FlowEntry,
    Resources,
    Trial,
    _check_key,
    _Model,
    check_training_keys,
    open_planned,
    prepare_trial,
    read_spec_file,
    resolve_flows,
    spec_error,
)

TUNE_FILE = "tune.json"
FORMAT = "uavflow-tune/1"
METRICS = {"success_rate": "eval_success_rate", "return": "eval_return_mean"}
KINDS = ("loguniform", "uniform", "int", "choice")
_NAME = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$"


class Asha(_Model):
    grace_steps: int = Field(ge=1, description="env steps before a trial can be stopped")
    reduction_factor: float = Field(3.0, gt=1)


class TuneSpec(_Model):
    """A validated tune spec (see the module docstring)."""

    name: str = Field(pattern=_NAME)
    algo: str
    seed: int = 0
    flow: str | FlowEntry = "builtin"
    steps: int = Field(ge=1)
    trials: int = Field(ge=1)
    space: dict[str, dict[str, Any]] = Field(min_length=1)
    overrides: dict[str, Any] = {}
    training: dict[str, Any] = {}
    metric: str = "success_rate"
    asha: Asha | None = None
    validation_episodes: int = Field(500, ge=1)
    resources: Resources = Resources()

    @field_validator("algo")
    @classmethod
    def _algo(cls, algo: str) -> str:
        if algo not in ALGOS:
            raise ValueError(f"unknown algo {algo!r}; choose from {', '.join(ALGOS)}")
        return algo

    @field_validator("metric")
    @classmethod
    def _metric(cls, metric: str) -> str:
        if metric not in METRICS:
            raise ValueError(f"unknown metric {metric!r}; choose {' or '.join(METRICS)}")
        return metric

    @field_validator("space")
    @classmethod
    def _space(cls, space: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        for key, dim in space.items():
            _check_key(key)
            if len(dim) != 1 or next(iter(dim)) not in KINDS:
                raise ValueError(f"space {key}: give one of {', '.join(KINDS)}, e.g. "
                                 f"{{loguniform: [1.0e-5, 1.0e-2]}}")
            kind, args = next(iter(dim.items()))
            if not isinstance(args, list) or not args:
                raise ValueError(f"space {key}: {kind} takes a list")
            if kind == "choice":
                if not all(isinstance(v, bool | int | float | str) for v in args):
                    raise ValueError(f"space {key}: choices must be numbers, booleans or "
                                     f"strings")
                continue
            numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in args)
            if len(args) != 2 or not numeric or not args[0] < args[1]:
                raise ValueError(f"space {key}: {kind} takes [low, high] with low < high")
            if kind == "loguniform" and args[0] <= 0:
                raise ValueError(f"space {key}: loguniform needs low > 0")
            if kind == "int" and not all(isinstance(v, int) for v in args):
                raise ValueError(f"space {key}: int takes integer bounds")
        return space

    @field_validator("training")
    @classmethod
    def _training(cls, training: dict[str, Any]) -> dict[str, Any]:
        return check_training_keys(training)

    @model_validator(mode="after")
    def _keys(self) -> TuneSpec:
        for key in self.overrides:
            _check_key(key)
            if key in self.space:
                raise ValueError(f"{key!r} is both in space and in overrides")
        if self.asha is not None and self.asha.grace_steps > self.steps:
            raise ValueError("asha.grace_steps must be <= steps")
        return self


def load_tune_spec(path: str | Path) -> TuneSpec:
    """Read and validate a tune spec file; the first problem as one ConfigError line."""
    from pydantic import ValidationError

    data = read_spec_file(path)
    try:
        return TuneSpec.model_validate(data)
    except ValidationError as exc:
        raise spec_error(exc, f"tune spec {path}") from None


def corners(spec: TuneSpec) -> list[dict[str, Any]]:
    """Two points of the space: every dimension at its low end, then at its high end
    (the first and last choice), to check the space resolves before anything starts."""
    out = []
    for end in (0, -1):
        out.append({k: next(iter(d.values()))[end] for k, d in spec.space.items()})
    return out


def run_spec(spec: TuneSpec, params: dict[str, Any]) -> dict[str, Any]:
    """The ``uavflow train``-style spec of a trial with ``params``."""
    from uavflow.runs.config import set_key

    out: dict[str, Any] = {}
    for key, value in {**spec.overrides, **params}.items():
        set_key(out, key, value)
    training = out.setdefault("training", {})
    training.update({**spec.training, "total_steps": spec.steps,
                     "threads": spec.resources.torch_threads})
    out.update({"algo": spec.algo, "seed": spec.seed})
    return out


@dataclass
class TunePlan:
    spec: TuneSpec
    tune_dir: Path
    flow: Any  # ResolvedFlow


def plan_tune(spec: TuneSpec, tunes_dir: str | Path) -> TunePlan:
    """Resolve the flow and check the corners of the space (nothing is written)."""
    for key in list(spec.space) + list(spec.overrides):
        if key in RESERVED:
            raise ConfigError(f"{key!r} cannot be tuned or overridden")
    from uavflow.sweeps.spec import SweepSpec

    flows = resolve_flows(SweepSpec(name=spec.name, algos=[spec.algo], flows=[spec.flow],
                                    steps=spec.steps))
    for i, params in enumerate(corners(spec)):
        trial = Trial(f"corner{i}", spec.algo, spec.seed, flows[0].name, params,
                      run_spec(spec, params))
        try:
            prepare_trial(trial, flows[0])
        except ConfigError as exc:
            raise ConfigError(str(exc).replace(f"trial corner{i}",
                                               f"space at {params}")) from None
    tune_dir = Path(tunes_dir).expanduser().resolve() / spec.name
    return TunePlan(spec, tune_dir, flows[0])


def _search_space(spec: TuneSpec) -> dict[str, Any]:
    from ray import tune

    out = {}
    for key, dim in spec.space.items():
        kind, args = next(iter(dim.items()))
        out[key] = {"loguniform": lambda a: tune.loguniform(*a),
                    "uniform": lambda a: tune.uniform(*a),
                    "int": lambda a: tune.randint(a[0], a[1] + 1),
                    "choice": tune.choice}[kind](args)
    return out


def trial_name(algo: str, trial_id: str) -> str:
    """A search trial's folder and row name, from Tune's trial id: ``ppo-lstm-tae492a4c``."""
    return f"{algo}-t{trial_id.rsplit('_', 1)[-1]}"


def _trainable(config: dict[str, Any], payload: dict[str, Any]) -> None:
    """One tune trial: train with the sampled params, report the score, then validate."""
    from ray import tune

    from uavflow.evaluate import VALIDATION_SEED, evaluate_run, write_result
    from uavflow.sweeps.ray_backend import _node
    from uavflow.sweeps.trial import run_trial

    spec: TuneSpec = payload["spec"]
    params = {k: config[k] for k in spec.space}
    tid = trial_name(spec.algo, tune.get_context().get_trial_id())
    run_dir = Path(payload["tune_dir"]) / tid
    metric = METRICS[spec.metric]
    trial = Trial(tid, spec.algo, spec.seed, payload["flow"]["name"], params,
                  run_spec(spec, params))

    def prepare() -> Any:
        return prepare_trial(trial, open_planned(payload["flow"]["name"],
                                                 payload["flow"]["planned"]))

    def report(metrics: dict[str, Any]) -> None:
        # The last evaluation is reported with the validation below: ASHA stops a trial
        # that reaches max_t at once.
        if (metrics.get("status") == "running" and metrics.get(metric) is not None
                and metrics["env_steps"] < spec.steps):
            tune.report({**metrics, "trial": tid, "params": params,
                         "score": float(metrics[metric])})

    final = run_trial(tid, run_dir, prepare, report, where=_node(), argv=payload["argv"])
    if final.get("status") != "finished":
        return
    result = evaluate_run(run_dir, "last", episodes=spec.validation_episodes,
                          seed=VALIDATION_SEED)
    paths = write_result(result, run_dir / "eval",
                         f"validation-last-n{spec.validation_episodes}-s{VALIDATION_SEED}")
    s = result.summary
    val = {"success_rate": s["rates"]["success"]["rate"], "return": s["return"]["mean"]}
    score = final.get(metric)
    tune.report({**final, "trial": tid, "params": params,
                 "score": float(score) if score is not None else -math.inf,
                 "validation": {**val, "episodes": spec.validation_episodes,
                                "seed": VALIDATION_SEED, "result": str(paths["json"])},
                 "val_score": float(val[spec.metric])})


@dataclass
class TuneOutcome:
    tune_dir: Path
    rows: list[dict[str, Any]]
    best: dict[str, Any] | None
    best_config: Path | None


def run_tune(plan: TunePlan, address: str | None = None, max_concurrent: int | None = None,
             num_cpus: int | None = None, note: Callable[[str], None] | None = None,
             argv: list[str] | None = None,
             on_event: Callable[[str, str, dict[str, Any]], None] | None = None
             ) -> TuneOutcome:
    """Search the space on Ray Tune; write ``tune.json``, ``trials.csv``, ``trials.md`` and
    ``best_config.json`` into the tune folder. ``on_event(trial, event, data)`` hears each
    trial's start, results and end (as ``uavflow sweep run``'s table does)."""
    from uavflow.sweeps.ray_backend import events_callback, import_ray, ray_session

    tell = note or (lambda _: None)
    if (plan.tune_dir / TUNE_FILE).exists():
        raise ConfigError(f"{plan.tune_dir} holds a search already; give the spec another "
                          f"name (a search is not resumed)")
    import_ray(address)
    import optuna
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler, FIFOScheduler
    from ray.tune.search.optuna import OptunaSearch

    optuna.logging.set_verbosity(optuna.logging.WARNING)

    spec = plan.spec
    atomic_write_json(plan.tune_dir / TUNE_FILE, {
        "format": FORMAT, "spec": spec.model_dump(mode="json"),
        "flow": plan.flow.as_json()})
    payload = {"spec": spec, "tune_dir": str(plan.tune_dir), "argv": list(argv or []),
               "flow": {"name": plan.flow.name, "planned": plan.flow.planned()}}
    scheduler = (ASHAScheduler(time_attr="env_steps", max_t=spec.steps,
                               grace_period=spec.asha.grace_steps,
                               reduction_factor=spec.asha.reduction_factor)
                 if spec.asha else FIFOScheduler())
    with ray_session(address, num_cpus) as cluster:
        tell(cluster)
        tuner = tune.Tuner(
            tune.with_resources(tune.with_parameters(_trainable, payload=payload),
                                {"cpu": spec.resources.cpus}),
            param_space=_search_space(spec),
            tune_config=tune.TuneConfig(
                metric="score", mode="max", num_samples=spec.trials, scheduler=scheduler,
                search_alg=OptunaSearch(seed=spec.seed), max_concurrent_trials=max_concurrent),
            run_config=tune.RunConfig(
                name="search", storage_path=str(plan.tune_dir / "tune"), verbose=0,
                callbacks=[events_callback(on_event, lambda t: trial_name(spec.algo,
                                                                          t.trial_id))]
                if on_event else None),
        )
        try:
            grid = tuner.fit()
        except Exception as exc:  # Tune wraps a failed experiment in its own errors
            raise UavflowError(f"Ray Tune failed: {' '.join(str(exc).split())[:300]}"
                               ) from None
        rows = [_row(r, spec) for r in grid]
    rows.sort(key=lambda r: r["trial"])
    done = [r for r in rows if r["val_score"] is not None]
    best = max(done, key=lambda r: r["val_score"]) if done else None
    best_path = None
    if best is not None:
        best_path = plan.tune_dir / "best_config.json"
        atomic_write_json(best_path, best_config(plan, best["params"]))
    write_trials(plan.tune_dir, spec, rows, best)
    return TuneOutcome(plan.tune_dir, rows, best, best_path)


def write_trials(folder: Path, spec: TuneSpec, rows: list[dict[str, Any]],
                 best: dict[str, Any] | None) -> None:
    """The search's record: ``trials.csv``, ``trials.md`` (every trial, then which knob
    separates the best half), ``trials.json`` and the figure ``trials.png``."""
    from uavflow.plots.tune import render_trials

    atomic_write_text(folder / "trials.csv", _csv(rows))
    atomic_write_text(folder / "trials.md", trials_markdown(spec, rows, best))
    atomic_write_json(folder / "trials.json", {"rows": rows, "best": best,
                                               "separation": separation(spec, rows)})
    render_trials(spec.space, rows, best, folder / "trials.png", title=spec.name,
                  metric=spec.metric.replace("_", " "), steps=spec.steps, label=word)


def _row(result: Any, spec: TuneSpec) -> dict[str, Any]:
    m = result.metrics or {}
    params = {k: (result.config or {}).get(k) for k in spec.space}
    steps = m.get("env_steps")
    if result.error is not None:
        state = "error"
    elif m.get("val_score") is not None:
        state = "completed"
    elif steps is not None and steps < spec.steps:
        state = "stopped early"
    else:
        state = "ended"
    return {"trial": m.get("trial") or str(result.path).rsplit("/", 1)[-1], "state": state,
            "params": params, "env_steps": steps, "score": m.get("score"),
            "val_score": m.get("val_score"),
            "error": " ".join(str(result.error).split())[-300:] if result.error else None}


def best_config(plan: TunePlan, params: dict[str, Any]) -> dict[str, Any]:
    """A config file for ``uavflow train --config``: the trial spec with the best params
    (flows named when not the built-in ones)."""
    doc = run_spec(plan.spec, params)
    if plan.flow.name != "builtin":
        doc["flow"] = plan.flow.train_path
        doc["eval_flow"] = plan.flow.eval_path
    return doc


def _csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    keys = sorted({k for r in rows for k in r["params"]})
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["trial", "state", *keys, "env_steps", "score", "val_score"])
    for r in rows:
        w.writerow([r["trial"], r["state"], *(json.dumps(r["params"].get(k)) for k in keys),
                    r["env_steps"], r["score"], r["val_score"]])
    return buf.getvalue()


#: Random splits of the trials into halves that give each knob's chance level.
CHANCE_DRAWS = 2000


def separation(spec: TuneSpec, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per knob, how far its values tell the top half of the trials that ran to the end (by
    validation score) from the bottom half, most separating first; empty under 4 such trials.

    A number's separation is |2 AUC - 1| (Mann-Whitney: the chance that a top-half value
    exceeds a bottom-half one, ties counting half), a choice's the total variation distance
    of the two halves' value frequencies: 0 when the halves look alike, 1 when no value is
    shared. With an odd count the middle trial belongs to neither half. ``chance`` is the
    95th percentile of the same measure over random splits of the same trials (seeded), so
    a knob at or under it separates no more than a coin would.
    """
    import numpy as np

    done = sorted((r for r in rows if r["val_score"] is not None),
                  key=lambda r: (-r["val_score"], r["trial"]))
    half = len(done) // 2
    if half < 2:
        return []
    rng = np.random.default_rng(0)
    splits = [rng.permutation(len(done)) for _ in range(CHANCE_DRAWS)]
    out = []
    for key, dim in spec.space.items():
        kind = next(iter(dim))
        values = [r["params"].get(key) for r in done]
        order = list(dict.fromkeys(dim["choice"])) if kind == "choice" else []

        def measure(a: list[Any], b: list[Any], kind: str = kind, order: list[Any] = order
                    ) -> float:
            if kind == "choice":
                return 0.5 * sum(abs(a.count(v) - b.count(v)) for v in order) / half
            return abs(2 * _auc(a, b) - 1)

        a, b = values[:half], values[len(done) - half:]
        sep = measure(a, b)
        chance = float(np.percentile([measure([values[i] for i in p[:half]],
                                              [values[i] for i in p[half:2 * half]])
                                      for p in splits], 95))
        if kind == "choice":
            lead = max(order, key=lambda v: a.count(v) - b.count(v))
            direction = f"more often {word(lead)}" if sep > 0 else "alike"
            said = f"top half {_counts(a, order)}; bottom half {_counts(b, order)}"
        else:
            wins = _auc(a, b)
            direction = "higher" if wins > 0.5 else "lower" if wins < 0.5 else "alike"
            said = (f"top half median {format_cell(_median(a))}; bottom half median "
                    f"{format_cell(_median(b))}")
        out.append({"knob": key, "kind": kind, "separation": sep, "chance": chance,
                    "top_half": direction, "detail": said})
    out.sort(key=lambda d: (-d["separation"], d["knob"]))
    return out


def _auc(a: list[float], b: list[float]) -> float:
    """The chance that a value of ``a`` exceeds one of ``b``, ties counting half."""
    return sum((x > y) + 0.5 * (x == y) for x in a for y in b) / (len(a) * len(b))


def _counts(values: list[Any], order: list[Any]) -> str:
    return ", ".join(f"{word(v)} x{values.count(v)}" for v in order if v in values)


def word(v: Any) -> str:
    """A value as a spec writes it: ``false``, ``cosine``, ``1,280``."""
    return format_cell(v, lambda x: json.dumps(x).strip('"'))


def _median(values: list[float]) -> float:
    v = sorted(values)
    return 0.5 * (v[(len(v) - 1) // 2] + v[len(v) // 2])


def trials_markdown(spec: TuneSpec, rows: list[dict[str, Any]], best: dict[str, Any] | None
                    ) -> str:
    keys = list(spec.space)
    metric = spec.metric.replace("_", " ")
    lines = [f"# Search {spec.name}", "",
             f"{spec.algo}, {spec.trials} trials of up to {spec.steps:,} env steps; TPE and "
             f"ASHA on the training-time evaluation {metric}; the best of the trials that ran "
             f"to the end on {spec.validation_episodes} validation episodes (seed 2000003).",
             "", f"| trial | state | {' | '.join(keys)} | env steps | {metric} (eval) "
             f"| {metric} (validation) |",
             "|---|---|" + "---:|" * (len(keys) + 3)]
    for r in rows:
        mark = " **best**" if best is not None and r["trial"] == best["trial"] else ""
        vals = " | ".join(format_cell(r["params"].get(k)) for k in keys)
        lines.append(f"| {r['trial']}{mark} | {r['state']} | {vals} | "
                     f"{format_cell(r['env_steps'])} | {format_cell(r['score'])} | "
                     f"{format_cell(r['val_score'])} |")
    sep = separation(spec, rows)
    done = sum(r["val_score"] is not None for r in rows)
    lines += ["", "## Which knob separates the best half", ""]
    if not sep:
        lines.append(f"Needs at least 4 trials that ran to the end ({done} did).")
    else:
        lines += [f"The {done} trials that ran to the end, split at their median {metric} on "
                  "validation: per knob, 0 when the two halves' values look alike and 1 when "
                  "they never overlap (numbers: |2 AUC - 1|; choices: total variation). Read it "
                  f"as a ranking of {len(sep)} knobs over {done} trials; chance = the 95th "
                  f"percentile over {CHANCE_DRAWS} random splits of the same trials, which a "
                  "knob must pass to separate more than a coin.", "",
                  "| knob | separation | chance (95 %) | top half's values | detail |",
                  "|---|---:|---:|---|---|"]
        lines += [f"| {d['knob']} | {d['separation']:.2f} | {d['chance']:.2f} | "
                  f"{d['top_half']} | {d['detail']} |" for d in sep]
    lines += ["", "Every trial's score against each knob: ![trials](trials.png)"]
    return "\n".join(lines) + "\n"


def format_cell(v: Any, other: Callable[[Any], str] = json.dumps) -> str:
    """A table cell: "-" for None, 4 significant digits, thousands separators, else ``other``."""
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, int) and not isinstance(v, bool):
        return f"{v:,}"
    return other(v)
