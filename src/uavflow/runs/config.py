"""The frozen, fully resolved configuration of a training run, and how it is resolved.

A user config file (JSON) has the shape of ``config.json`` with everything optional, plus two
preset selectors::

    {"algo": "ppo-lstm", "preset": "default", "seed": 0, "flow": "path.nc",
     "env": {"preset": "default", "max_steps": 80}, "agent": {"lr": 3e-4},
     "training": {"total_steps": 200000}}

``env_kind`` picks the environment: ``"urban"`` (default; ``env`` is an env preset name
plus :class:`~uavflow.envs.config.EnvConfig` overrides), ``"urban3d"`` (``uavflow/UrbanFlow3D-v0``
on a 3D record: a preset name plus :class:`~uavflow.envs.config3d.EnvConfig3D` overrides) or
``"zermelo"`` (``env`` holds :class:`~uavflow.envs.zermelo.ZermeloConfig` fields; there are
no presets).

Resolution order (later wins): agent/env preset < config file < ``--set key=value`` (dotted,
value parsed as JSON, else taken as a string) < explicit CLI flags (``--flow``, ``--steps``,
``--seed``). Any unknown key or wrong type is a :class:`~uavflow.errors.ConfigError`.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Literal, get_args

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    model_serializer,
    model_validator,
)

from uavflow._version import __version__
from uavflow.agents.config import CONFIG_CLASSES, AgentConfig, PresetName, _preset_values
from uavflow.envs.config import EnvConfig
from uavflow.envs.config3d import EnvConfig3D
from uavflow.envs.zermelo import ZermeloConfig
from uavflow.errors import ConfigError

EnvKind = Literal["urban", "urban3d", "zermelo"]
AnyEnvConfig = EnvConfig | EnvConfig3D | ZermeloConfig
ENV_CLASSES: dict[str, type[AnyEnvConfig]] = {"urban": EnvConfig, "urban3d": EnvConfig3D,
                                              "zermelo": ZermeloConfig}
_ZERMELO = TypeAdapter(ZermeloConfig)  # type-checks the fields of the plain dataclass


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class FlowRef(_Frozen):
    """A flow record and its content, checked again on resume and evaluation.

    A user's file is named by its absolute ``path``; a built-in record by its name
    (``builtin``: ``<case>_<key>_<split>``), found or regenerated in whichever cache is
    current. ``content`` holds the per-item digests of :mod:`uavflow.flow.identity`. Runs
    made before content digests froze the file's ``path`` and whole-file ``sha256``: such a
    path names a built-in record when the file name does (see :meth:`_legacy`).

    A city family's split is named by its manifest (``family``, an absolute path), the
    ``split`` and the ``record`` its layouts fly; ``content`` then holds each layout's record
    digest and ``family_key`` the whole family's identity
    (:func:`uavflow.flow.family.family_key`), so that the test split a run is evaluated on
    is the one its training and validation layouts were split from.
    """

    path: str | None = None
    builtin: str | None = None
    family: str | None = None
    split: str | None = None
    record: str | None = None
    family_key: str | None = None
    content: dict[str, str] | None = None
    sha256: str | None = None

    @model_validator(mode="before")
    @classmethod
    def _legacy(cls, data: Any) -> Any:
        # {path: <a cache dir>/urban_<key>_<split>.nc, sha256} -> the built-in record of that
        # name; with the content the legacy table knows for that sha256.
        if not (isinstance(data, dict) and data.get("path") and not data.get("builtin")
                and not data.get("content")):
            return data
        from uavflow.flow.identity import LEGACY_BUILTINS, builtin_name

        name = builtin_name(data["path"])
        if name is None:
            return data
        known = LEGACY_BUILTINS.get(str(data.get("sha256")))
        if known is not None and known[0] == name:
            return {"builtin": name, "content": known[1]}
        return {"builtin": name, "sha256": data.get("sha256")}

    @model_validator(mode="after")
    def _one_source(self) -> FlowRef:
        if sum(v is not None for v in (self.path, self.builtin, self.family)) != 1:
            raise ValueError("a flow reference names one of a path, a built-in record or a "
                             "family manifest")
        if (self.family is None) != (None in (self.split, self.record, self.family_key)):
            raise ValueError("a family reference names its manifest, split, record and "
                             "family key (and only a family reference does)")
        if self.family is not None and self.content is None:
            raise ValueError("a family reference needs its layouts' content digests")
        if self.content is None and self.sha256 is None:
            raise ValueError("a flow reference needs its content digests (or a sha256)")
        return self

    @model_serializer(mode="wrap")
    def _drop_none(self, handler: Any) -> dict[str, Any]:
        return {k: v for k, v in handler(self).items() if v is not None}

    @property
    def key(self) -> str:
        """The record's identity: its content digest (or, for an old run's file, its sha256)."""
        from uavflow.flow.identity import content_digest, legacy_key

        return content_digest(self.content) if self.content else legacy_key(str(self.sha256))

    @property
    def label(self) -> str:
        """How messages name the record."""
        if self.family is not None:
            return f"family {self.family} ({self.split} layouts, {self.record} records)"
        return f"built-in record {self.builtin}" if self.builtin else f"flow file {self.path}"


class TrainingConfig(_Frozen):
    total_steps: int = Field(200_000, ge=1, description="env steps (rounded up to iterations)")
    eval_every: int = Field(5, ge=1, description="iterations between evaluations (paper: 5)")
    eval_episodes: int = Field(100, ge=1)
    eval_envs: int = Field(100, ge=1, description="sub-envs of the evaluation env")
    eval_seed: int = Field(1_000_003, description="seed of the held-out start states")
    checkpoint_every: int = Field(10, ge=1, description="iterations between checkpoints")
    threads: int = Field(1, ge=1, description="torch threads (1 is fastest for these nets)")
    tensorboard: bool = False


class RunConfig(_Frozen):
    """Everything a run depends on; ``config.json`` of a run directory."""

    algo: str
    seed: int = 0
    flow: FlowRef
    eval_flow: FlowRef
    env_kind: EnvKind = "urban"
    env: AnyEnvConfig
    eval_env: AnyEnvConfig
    agent: AgentConfig
    training: TrainingConfig = TrainingConfig()
    uavflow_version: str = __version__

    @model_validator(mode="before")
    @classmethod
    def _envs_of_kind(cls, data: Any) -> Any:
        # Parse env sections by env_kind, not by trying both classes of the union.
        if isinstance(data, dict) and data.get("env_kind", "urban") in ENV_CLASSES:
            kind = data.get("env_kind", "urban")
            data = {**data, **{k: _load_env(kind, data[k]) for k in ("env", "eval_env")
                               if isinstance(data.get(k), dict)}}
        return data

    @model_validator(mode="after")
    def _envs_match_kind(self) -> RunConfig:
        want = ENV_CLASSES[self.env_kind]
        for name in ("env", "eval_env"):
            if not isinstance(getattr(self, name), want):
                raise ValueError(f"{name} must be a {want.__name__} for env_kind "
                                 f"{self.env_kind!r}")
        agent, limit = self.agent, getattr(self.env, "max_steps", None)
        if getattr(agent, "complete_episodes", False) and limit is not None and (
                agent.rollout_steps < limit):
            raise ValueError(f"agent.complete_episodes needs agent.rollout_steps >= "
                             f"env.max_steps ({agent.rollout_steps} < {limit}): an episode "
                             f"must fit in one rollout to be complete")
        if self.env_kind != "urban" and (getattr(agent, "privileged_critic", False)
                                         or getattr(agent, "aux_motion_coef", 0.0) > 0):
            raise ValueError(f"agent.privileged_critic and agent.aux_motion_coef need the "
                             f"2D urban env's privileged state, not env_kind "
                             f"{self.env_kind!r}")
        return self


def _load_env(kind: str, data: dict[str, Any]) -> AnyEnvConfig:
    if kind != "zermelo":
        return ENV_CLASSES[kind].model_validate(data)
    return _ZERMELO.validate_python(dataclasses.asdict(ZermeloConfig.load(data)))


def _error(exc: ValidationError, prefix: str = "") -> ConfigError:
    first = exc.errors()[0]
    where = ".".join(filter(None, [prefix, *(str(p) for p in first["loc"])]))
    value = first.get("input")
    shown = "" if isinstance(value, dict) else f" (got {value!r})"
    return ConfigError(f"invalid config at {where or 'top level'}: {first['msg']}{shown}")


def read_config_file(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"config file {path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a JSON object")
    return data


def apply_sets(spec: dict[str, Any], sets: list[str]) -> dict[str, Any]:
    """Apply ``key.sub=value`` assignments to a nested dict (copy)."""
    out = json.loads(json.dumps(spec))
    for item in sets:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set expects key=value, got {item!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        set_key(out, key, value, "--set")
    return out


def set_key(spec: dict[str, Any], key: str, value: Any, what: str = "override") -> None:
    """``spec[a][b][c] = value`` for ``key = "a.b.c"`` (sections created as needed)."""
    node = spec
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{what} {key}: {part} is not a section")
    node[parts[-1]] = value


def _env_config(kind: str, spec: Any, where: str) -> AnyEnvConfig:
    if spec is not None and not isinstance(spec, dict):
        raise ConfigError(f"invalid config at {where}: must be an object")
    spec = dict(spec or {})
    try:
        if kind == "zermelo":
            return _load_env(kind, spec)
        preset = spec.pop("preset", "default")
        return ENV_CLASSES[kind].preset(preset, **spec)
    except ValidationError as exc:
        raise _error(exc, where) from None
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def resolve(
    spec: dict[str, Any],
    flow_ref: FlowRef,
    eval_flow_ref: FlowRef,
) -> RunConfig:
    """The RunConfig for a user spec (after ``--set`` and CLI flags were merged into it)."""
    spec = dict(spec)
    known = {"algo", "preset", "seed", "flow", "eval_flow", "env_kind", "env", "eval_env",
             "agent", "training"}
    unknown = sorted(set(spec) - known)
    if unknown:
        raise ConfigError(f"invalid config: unknown key(s) {unknown}; known: {sorted(known)}")
    algo = spec.get("algo")
    if algo not in CONFIG_CLASSES:
        raise ConfigError(f"unknown algo {algo!r}; choose one of {', '.join(CONFIG_CLASSES)}")
    preset = spec.get("preset", "default")
    if preset not in get_args(PresetName):
        raise ConfigError(f"unknown agent preset {preset!r}; choose one of "
                          f"{', '.join(get_args(PresetName))}")
    agent_spec = spec.get("agent") or {}
    if not isinstance(agent_spec, dict):
        raise ConfigError("invalid config at agent: must be an object")
    agent_dict = {**_preset_values(algo, preset), **agent_spec, "algo": algo}
    try:
        agent = CONFIG_CLASSES[algo].model_validate(agent_dict)
    except ValidationError as exc:
        raise _error(exc, "agent") from None
    kind = spec.get("env_kind", "urban")
    if kind not in ENV_CLASSES:
        raise ConfigError(f"unknown env_kind {kind!r}; choose one of {', '.join(ENV_CLASSES)}")
    env = _env_config(kind, spec.get("env"), "env")
    eval_env = _env_config(kind, spec["eval_env"], "eval_env") if "eval_env" in spec else env
    try:
        return RunConfig.model_validate({
            "algo": algo, "seed": spec.get("seed", 0), "flow": flow_ref,
            "eval_flow": eval_flow_ref, "env_kind": kind, "env": env, "eval_env": eval_env,
            "agent": agent,
            "training": spec.get("training") or {},
        })
    except ValidationError as exc:
        raise _error(exc) from None


def load_run_config(path: str | Path) -> RunConfig:
    """``config.json`` of a run directory."""
    path = Path(path)
    try:
        return RunConfig.model_validate_json(path.read_bytes())
    except FileNotFoundError:
        raise ConfigError(f"{path} does not exist: not a run directory") from None
    except ValidationError as exc:
        raise ConfigError(f"{path} is damaged: {_error(exc)}") from None
