"""The sweep spec: a grid of training runs, validated whole before anything starts.

A spec (YAML or JSON) names the runs of one experiment::

    name: motion-lr            # the sweep's folder: <sweeps-dir>/motion-lr/
    algos: [ppo-lstm, ppo]
    seeds: [0, 1, 2]
    grid:                      # swept --set overrides: every combination is a cell
      env.sensors.motion: [false, true]
      agent.lr: [1.0e-4, 3.0e-4]
    overrides:                 # fixed --set overrides of every trial (not in trial ids)
      env.max_steps: 80
    algo_overrides:            # fixed overrides of one algo's trials
      ppo-lstm: {agent.skip: true}
    flows: [builtin]           # or file paths, or {name, train, eval} objects
    steps: {ppo-lstm: 8000000, ppo: 8000000}   # or one number for every algo
    training: {eval_every: 5, checkpoint_every: 10}   # the run's training.* keys
    resources: {cpus: 1, torch_threads: 1}            # per trial
    paper: {ppo: [75.6, 18.6]}  # published SR %, CR % the report prints beside ours

Trials are the product algos x grid x flows x seeds; each is an ordinary run directory
``<sweeps-dir>/<name>/<trial id>/`` whose id is readable and deterministic, e.g.
``ppo-lstm-motion=true-lr=0.0003-s0``. :func:`plan_sweep` resolves every trial's run config
the way ``uavflow train`` does (presets, overrides, flows opened and hashed, env and agent
built once), so a bad spec fails before a folder exists.
"""

from __future__ import annotations

import itertools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from uavflow._version import __version__
from uavflow.errors import ConfigError

ALGOS = ("ppo-lstm", "ppo", "td3")
FORMAT = "uavflow-sweep/1"
SWEEP_FILE = "sweep.json"
#: Run keys that the spec sets through its own fields, never through overrides.
RESERVED = {"algo": "algos", "seed": "seeds", "flow": "flows", "eval_flow": "flows",
            "training.total_steps": "steps", "training.threads": "resources.torch_threads"}
#: ``training.*`` keys a spec may set (the rest come from steps and resources).
TRAINING_KEYS = ("eval_every", "eval_episodes", "eval_envs", "eval_seed", "checkpoint_every",
                 "tensorboard")
_NAME = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def check_training_keys(training: dict[str, Any]) -> dict[str, Any]:
    """A spec's ``training`` section: only :data:`TRAINING_KEYS`; the steps and threads come
    from the spec's own fields."""
    for key in training:
        if f"training.{key}" in RESERVED:
            raise ValueError(f"training.{key} is set by {RESERVED[f'training.{key}']}")
        if key not in TRAINING_KEYS:
            raise ValueError(f"unknown training key {key!r}; known: {', '.join(TRAINING_KEYS)}")
    return training


class FlowEntry(_Model):
    """A training record and its evaluation (held-out) record; ``eval`` defaults to
    ``train``, as with ``uavflow train --flow``."""

    name: str | None = Field(None, pattern=_NAME)
    train: str
    eval: str | None = None


class Resources(_Model):
    cpus: float = Field(1.0, gt=0, description="Ray CPUs reserved per trial")
    torch_threads: int = Field(1, ge=1, description="training.threads of each run")


class SweepSpec(_Model):
    """A validated sweep spec (see the module docstring)."""

    name: str = Field(pattern=_NAME)
    algos: list[str] = Field(min_length=1)
    seeds: list[int] = Field([0], min_length=1)
    grid: dict[str, list[Any]] = {}
    overrides: dict[str, Any] = {}
    algo_overrides: dict[str, dict[str, Any]] = {}
    flows: list[str | FlowEntry] = Field(["builtin"], min_length=1)
    steps: int | dict[str, int]
    training: dict[str, Any] = {}
    resources: Resources = Resources()
    #: Published (SR %, CR %) per algo that the report prints beside ours, e.g. the table of
    #: the paper the sweep reproduces; only the report reads it.
    paper: dict[str, tuple[float, float]] = {}

    @field_validator("algos")
    @classmethod
    def _known_algos(cls, algos: list[str]) -> list[str]:
        bad = [a for a in algos if a not in ALGOS]
        if bad:
            raise ValueError(f"unknown algo {bad[0]!r}; choose from {', '.join(ALGOS)}")
        if len(set(algos)) != len(algos):
            raise ValueError("an algo is listed twice")
        return algos

    @field_validator("paper")
    @classmethod
    def _paper_rates(cls, paper: dict[str, tuple[float, float]]
                     ) -> dict[str, tuple[float, float]]:
        for algo, rates in paper.items():
            if algo not in ALGOS:
                raise ValueError(f"paper: unknown algo {algo!r}; choose from {', '.join(ALGOS)}")
            if not all(0 <= r <= 100 for r in rates):
                raise ValueError(f"paper: {algo}'s SR and CR are percentages, got {list(rates)}")
        return paper

    @field_validator("seeds")
    @classmethod
    def _distinct_seeds(cls, seeds: list[int]) -> list[int]:
        if len(set(seeds)) != len(seeds):
            raise ValueError("a seed is listed twice")
        return seeds

    @field_validator("grid")
    @classmethod
    def _grid_lists(cls, grid: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in grid.items():
            _check_key(key)
            if not values:
                raise ValueError(f"grid key {key!r} has no values")
            if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
                raise ValueError(f"grid key {key!r} lists a value twice")
        return grid

    @field_validator("overrides")
    @classmethod
    def _override_keys(cls, overrides: dict[str, Any]) -> dict[str, Any]:
        for key in overrides:
            _check_key(key)
        return overrides

    @field_validator("training")
    @classmethod
    def _training_keys(cls, training: dict[str, Any]) -> dict[str, Any]:
        return check_training_keys(training)

    @model_validator(mode="after")
    def _per_algo(self) -> SweepSpec:
        for algo, overrides in self.algo_overrides.items():
            if algo not in self.algos:
                raise ValueError(f"algo_overrides names {algo!r}, which is not in algos")
            for key in overrides:
                _check_key(key)
        if isinstance(self.steps, dict):
            missing = [a for a in self.algos if a not in self.steps]
            extra = [a for a in self.steps if a not in self.algos]
            if missing or extra:
                raise ValueError(f"steps must give every algo of algos, and only those "
                                 f"(missing {missing}, extra {extra})")
        budgets = self.steps.values() if isinstance(self.steps, dict) else [self.steps]
        if any(s < 1 for s in budgets):
            raise ValueError("steps must be >= 1")
        for key in self.grid:
            if key in self.overrides:
                raise ValueError(f"{key!r} is both in grid and in overrides")
        return self

    def steps_of(self, algo: str) -> int:
        return self.steps[algo] if isinstance(self.steps, dict) else self.steps


def _check_key(key: str) -> None:
    if not key or any(not part for part in key.split(".")):
        raise ValueError(f"override key {key!r} is not a dotted key such as agent.lr")
    if key in RESERVED or key.split(".")[0] in ("flow", "eval_flow"):
        raise ValueError(f"{key!r} cannot be overridden; the spec's "
                         f"{RESERVED.get(key, 'flows')} sets it")


# -- reading --------------------------------------------------------------------------------------
def read_spec_file(path: str | Path) -> dict[str, Any]:
    """The raw mapping of a YAML (``.yaml``/``.yml``) or JSON spec file."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"sweep spec {path} does not exist") from None
    except OSError as exc:
        raise ConfigError(f"cannot read sweep spec {path}: {exc}") from None
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ConfigError(f"sweep spec {path} is not valid YAML: "
                              f"{' '.join(str(exc).split())}") from None
    else:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"sweep spec {path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"sweep spec {path} must hold a mapping (name, algos, ...)")
    return data


def parse_spec(data: dict[str, Any], source: str = "sweep spec") -> SweepSpec:
    """Validate a raw spec; the first problem as one :class:`ConfigError` line."""
    try:
        return SweepSpec.model_validate(data)
    except ValidationError as exc:
        raise spec_error(exc, source) from None


def spec_error(exc: ValidationError, source: str) -> ConfigError:
    """The first problem of a spec as one line: where, what, and the value given."""
    first = exc.errors()[0]
    where = ".".join(str(p) for p in first["loc"]) or "top level"
    msg = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    value = first.get("input")
    shown = "" if isinstance(value, dict | list) or first["type"] == "missing" \
        else f" (got {value!r})"
    return ConfigError(f"invalid {source} at {where}: {msg}{shown}")


def load_spec(path: str | Path) -> SweepSpec:
    return parse_spec(read_spec_file(path), f"sweep spec {path}")


# -- trials ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ResolvedFlow:
    """A spec flow entry, opened and hashed (``refs``: FlowRef of train and eval)."""

    name: str
    train: Any  # uavflow.runs.FlowRef
    eval: Any
    train_field: Any = field(repr=False, compare=False)  # FlowField
    eval_field: Any = field(repr=False, compare=False)

    @property
    def train_path(self) -> str:
        """The training record's file here."""
        return str(self.train_field.path)

    @property
    def eval_path(self) -> str:
        return str(self.eval_field.path)

    def planned(self) -> dict[str, Any]:
        """What a trial's worker needs to open the same records (:func:`open_planned`)."""
        return {"train": self.train.model_dump(mode="json"),
                "eval": self.eval.model_dump(mode="json")}

    def as_json(self) -> dict[str, Any]:
        return {"name": self.name, "train": self.train.model_dump(),
                "eval": self.eval.model_dump()}


@dataclass(frozen=True)
class Trial:
    """One run of the sweep: its id, what varies, and the ``uavflow train``-style spec."""

    id: str
    algo: str
    seed: int
    flow: str
    overrides: dict[str, Any]  # the grid values of this cell
    run_spec: dict[str, Any]  # the spec uavflow.runs.prepare takes (flows apart)

    @property
    def cell(self) -> tuple[str, str, str]:
        """(algo, overrides as canonical JSON, flow): the trials that differ only by seed."""
        return self.algo, json.dumps(self.overrides, sort_keys=True), self.flow


def format_value(value: Any) -> str:
    """A grid value as it appears in a trial id: JSON-like and filesystem-safe."""
    text = value if isinstance(value, str) else json.dumps(value, sort_keys=True,
                                                           separators=(",", ":"))
    return re.sub(r"[^A-Za-z0-9._+-]", "_", text)


def _short_keys(keys: list[str]) -> dict[str, str]:
    """Each grid key by its last part (``env.sensors.motion`` -> ``motion``) unless two keys
    share it, then in full."""
    last = [k.rsplit(".", 1)[-1] for k in keys]
    return {k: (s if last.count(s) == 1 else k) for k, s in zip(keys, last, strict=True)}


def expand_trials(spec: SweepSpec, flow_names: list[str]) -> list[Trial]:
    """Every trial, in order algos x grid x flows x seeds, with unique readable ids."""
    from uavflow.runs.config import set_key

    keys = list(spec.grid)
    short = _short_keys(keys)
    trials = []
    for algo in spec.algos:
        for combo in itertools.product(*(spec.grid[k] for k in keys)):
            cell = dict(zip(keys, combo, strict=True))
            for flow in flow_names:
                for seed in spec.seeds:
                    parts = [algo, *(f"{short[k]}={format_value(v)}" for k, v in cell.items())]
                    if len(flow_names) > 1:
                        parts.append(f"flow={flow}")
                    parts.append(f"s{seed}")
                    run_spec: dict[str, Any] = {}
                    fixed = {**spec.overrides, **spec.algo_overrides.get(algo, {}), **cell}
                    for key, value in fixed.items():
                        set_key(run_spec, key, value)
                    training = run_spec.setdefault("training", {})
                    if not isinstance(training, dict):
                        raise ConfigError("override training: must be a section")
                    training.update({**spec.training, "total_steps": spec.steps_of(algo),
                                     "threads": spec.resources.torch_threads})
                    run_spec.update({"algo": algo, "seed": seed})
                    trials.append(Trial("-".join(parts), algo, seed, flow, cell, run_spec))
    seen: dict[str, Trial] = {}
    for t in trials:
        if t.id in seen:
            raise ConfigError(f"trials {seen[t.id].overrides} and {t.overrides} get the same "
                              f"id {t.id!r}; make the grid values differ in letters or digits")
        seen[t.id] = t
    return trials


def resolve_flows(spec: SweepSpec) -> list[ResolvedFlow]:
    """Open (validate) and hash every flow of the spec, once each."""
    from uavflow.runs.trainer import default_flow_refs

    out: list[ResolvedFlow] = []
    for entry in spec.flows:
        if entry == "builtin":
            train_path, eval_path = default_flow_refs()
            name = "builtin"
        else:
            if isinstance(entry, str):
                entry = FlowEntry(train=entry)
            train_path = Path(entry.train)
            eval_path = Path(entry.eval) if entry.eval else train_path
            name = entry.name or format_value(train_path.stem)
        if any(f.name == name for f in out):
            raise ConfigError(f"two flows of the spec are named {name!r}; give them names")
        out.append(open_flows(name, train_path, eval_path))
    return out


def open_flows(name: str, train_path: str | Path, eval_path: str | Path) -> ResolvedFlow:
    """Open (validate) and hash a training record and its evaluation record; a family
    manifest trains on its train layouts and evaluates on its val layouts (as ``uavflow
    train --flow`` does)."""
    from uavflow.envs.layouts import is_manifest
    from uavflow.runs.trainer import flow_ref, same_file

    train, train_field = flow_ref(train_path)
    if is_manifest(eval_path):
        ev, eval_field = flow_ref(eval_path, "val", "heldout")
        return ResolvedFlow(name, train, ev, train_field, eval_field)
    if same_file(eval_path, train_path):
        return ResolvedFlow(name, train, train, train_field, train_field)
    ev, eval_field = flow_ref(eval_path)
    return ResolvedFlow(name, train, ev, train_field, eval_field)


def open_planned(name: str, planned: dict[str, Any]) -> ResolvedFlow:
    """The records of :meth:`ResolvedFlow.planned` on this node (a built-in record found in,
    or generated into, this node's cache), refused in one line naming what changed when a
    record's content is not the planned one."""
    from uavflow.runs import FlowRef
    from uavflow.runs.trainer import open_ref

    train, ev = (FlowRef.model_validate(planned[k]) for k in ("train", "eval"))
    def checked(ref: FlowRef) -> Any:
        return open_ref(ref, f"flow {name}", "the sweep was planned")

    train_field = checked(train)
    eval_field = train_field if ev == train else checked(ev)
    return ResolvedFlow(name, train, ev, train_field, eval_field)


def prepare_trial(trial: Trial, flow: ResolvedFlow) -> Any:
    """The checked :class:`uavflow.runs.Prepared` of a trial, as ``uavflow.runs.prepare``
    makes it (resolve, freeze the flow constants, build env and agent), on opened flows."""
    from uavflow.runs.config import resolve
    from uavflow.runs.trainer import check, freeze_flow_constants

    try:
        config = resolve(trial.run_spec, flow.train, flow.eval)
        return check(freeze_flow_constants(config, flow.train_field), flow.train_field,
                     flow.eval_field)
    except ConfigError as exc:
        raise ConfigError(f"trial {trial.id}: {exc}") from None


@dataclass
class SweepPlan:
    """A validated sweep: spec, opened flows, trials and their resolved run configs."""

    spec: SweepSpec
    sweep_dir: Path
    flows: list[ResolvedFlow]
    trials: list[Trial]
    configs: dict[str, Any]  # trial id -> RunConfig

    def flow(self, name: str) -> ResolvedFlow:
        return next(f for f in self.flows if f.name == name)

    def document(self) -> dict[str, Any]:
        """The resolved spec as stored in ``sweep.json``."""
        return {
            "format": FORMAT, "name": self.spec.name, "uavflow_version": __version__,
            "spec": self.spec.model_dump(mode="json"),
            "flows": [f.as_json() for f in self.flows],
            "trials": [{"id": t.id, "algo": t.algo, "seed": t.seed, "flow": t.flow,
                        "overrides": t.overrides,
                        "config": self.configs[t.id].model_dump(mode="json")}
                       for t in self.trials],
        }


def plan_sweep(spec: SweepSpec, sweeps_dir: str | Path) -> SweepPlan:
    """Resolve and check every trial (nothing is written). Trials that differ only in the
    seed share one env/agent check."""
    flows = resolve_flows(spec)
    trials = expand_trials(spec, [f.name for f in flows])
    configs: dict[str, Any] = {}
    checked: dict[tuple[str, str, str], Any] = {}
    for t in trials:
        flow = next(f for f in flows if f.name == t.flow)
        if t.cell not in checked:
            checked[t.cell] = prepare_trial(t, flow).config
            configs[t.id] = checked[t.cell]
        else:
            configs[t.id] = checked[t.cell].model_copy(update={"seed": t.seed})
        if configs[t.id].seed != t.seed:  # pragma: no cover - resolve keeps the seed
            raise ConfigError(f"trial {t.id}: seed not applied")
    return SweepPlan(spec, Path(sweeps_dir).expanduser().resolve() / spec.name, flows, trials,
                     configs)


# -- a changed spec under the same name -----------------------------------------------------------
def _flat(obj: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(obj, dict) and obj:
        out: dict[str, Any] = {}
        for k, v in obj.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: obj}


def _short(value: Any, limit: int = 60) -> str:
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """``key old -> new`` for every dotted key whose value differs."""
    a, b = _flat(old), _flat(new)
    out = []
    for key in sorted(set(a) | set(b)):
        if key not in a:
            out.append(f"{key} added ({_short(b[key])})")
        elif key not in b:
            out.append(f"{key} removed (was {_short(a[key])})")
        elif a[key] != b[key]:
            out.append(f"{key} {_short(a[key])} -> {_short(b[key])}")
    return out


def _comparable(doc: dict[str, Any]) -> dict[str, Any]:
    """What must not change for a sweep to go on: the spec (less the CPUs per trial, which
    only schedule, and the published numbers, which only the report reads), the flows with
    their identities, and every trial's resolved config (less the uavflow version)."""
    spec = json.loads(json.dumps(doc.get("spec", {})))
    spec.get("resources", {}).pop("cpus", None)
    spec.pop("paper", None)
    trials = {t["id"]: _same_refs({k: v for k, v in t.get("config", {}).items()
                                   if k != "uavflow_version"}, ("flow", "eval_flow"))
              for t in doc.get("trials", [])}
    return {"spec": spec,
            "flows": {f["name"]: _same_refs(f, ("train", "eval")) for f in doc.get("flows", [])},
            "trials": trials}


def _same_refs(doc: dict[str, Any], keys: tuple[str, ...]) -> dict[str, Any]:
    """``doc`` with its flow references as a run reads them (an old sweep's built-in record
    by path and sha256 as the built-in record of that name)."""
    from uavflow.runs.config import FlowRef

    out = dict(doc)
    for k in keys:
        if isinstance(out.get(k), dict):
            try:
                out[k] = FlowRef.model_validate(out[k]).model_dump(mode="json")
            except ValueError:
                pass  # a damaged entry: compared as written, so the difference is named
    return out


def check_unchanged(stored: dict[str, Any], plan: SweepPlan) -> None:
    """Refuse, in one line naming what changed, a spec that differs from the stored one."""
    old, new = _comparable(stored), _comparable(plan.document())
    diff = differences(old["spec"], new["spec"])
    diff += differences({"flows": old["flows"]}, {"flows": new["flows"]})
    if not diff:
        added = sorted(set(new["trials"]) - set(old["trials"]))
        removed = sorted(set(old["trials"]) - set(new["trials"]))
        diff += [f"trial {t} added" for t in added] + [f"trial {t} removed" for t in removed]
        for tid in sorted(set(old["trials"]) & set(new["trials"])):
            changed = differences(old["trials"][tid], new["trials"][tid])
            if changed:
                diff.append(f"trial {tid} resolves differently now ({'; '.join(changed[:3])})")
    if diff:
        shown = "; ".join(diff[:6]) + (f"; and {len(diff) - 6} more" if len(diff) > 6 else "")
        raise ConfigError(f"sweep {plan.spec.name!r} in {plan.sweep_dir.parent} was started "
                          f"with another spec (changed: {shown}); keep the spec, or give the "
                          f"sweep a new name")


def read_sweep_file(sweep_dir: str | Path) -> dict[str, Any] | None:
    """The stored resolved spec of a sweep folder, None when there is none."""
    path = Path(sweep_dir) / SWEEP_FILE
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path} is damaged: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ConfigError(f"{path} is not a uavflow sweep file (format {FORMAT!r})")
    return doc
