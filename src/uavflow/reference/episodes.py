"""Per-episode reference of an evaluation: both bounds and the feasibility class, cached.

For an evaluation's episodes (fixed by its flow record, env config, seed and sub-envs):

- ``t_lower``: the level-set arrival time (:mod:`uavflow.reference.level_set`) from the
  episode's start snapshot of a vehicle whose own speed is bounded by the env's cap (plus
  its within-step overshoot) and by what the acceleration limit allows from the initial
  speed: a bound without turn-rate limits or the thrust's direction along the heading;
- ``t_upper`` / ``steps_upper``: the fastest open-loop flight that the trajectory optimiser
  (:mod:`uavflow.reference.trajopt`) found from the initial guesses :data:`GUESSES` (the
  ``straight`` and ``planner`` baselines' own flights of the same episodes, and the
  level-set vehicle's optimal path flown by the baselines' tracking controller), replayed
  successfully through the real env (inf / 0 without one);
- ``class``: ``feasible`` when such a replay succeeded, ``infeasible`` when the front cannot
  reach the target within the horizon (with the margin :data:`LOWER_MARGIN` for the scheme's
  error, which overestimates arrival times by at most ~1 % in the tests), else
  ``undecided``. Feasible is *dynamic* feasibility: the proving flights are open-loop
  controls optimised with the flow known, or policies with other sensors, so a feasible
  episode need not be solvable from a given agent's observations.

This reference does not depend on the pilot being evaluated, nor on what it observes or
is rewarded for, so it is cached once per (flow record content, env dynamics, episode set,
solver settings) under ``<uavflow cache>/reference/``: the ``paper`` and ``default``
presets share it. :func:`with_pilot` adds a pilot's own flights as one more
guess (cached per pilot by the sha256 of its actions), and :func:`compare` /
:func:`reference_summary` set the pilot against both: its successes certify their episodes
feasible too (the env is deterministic), and T_RL / T_upper is reported in env steps (both
flights end on the step whose segment enters the target disc).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from uavflow.envs.config import EnvConfig
from uavflow.envs.core import EnvCore
from uavflow.errors import UavflowError
from uavflow.evaluate.evaluation import (
    DEFAULT_ENVS,
    DEFAULT_EPISODES,
    evaluate_baseline,
    evaluate_pilot,
    load_result,
    load_trajectories,
    open_run,
)
from uavflow.flights.pilots import PilotOutput
from uavflow.flights.runner import EvalResult
from uavflow.flow.dataset import FlowField
from uavflow.io import atomic_path
from uavflow.reference.level_set import optimal_paths
from uavflow.reference.trajopt import Episodes, Solver, track_paths, upper_bounds

CLASSES = ("feasible", "infeasible", "undecided")
#: Relative margin on the horizon before the level-set time counts as infeasible.
LOWER_MARGIN = 0.05
GUESSES = ("straight", "planner", "level_set")
#: The optimiser's settings for the reference (their cost and accuracy:
#: benchmarks/results/reference_1000.md).
SOLVER = Solver()
#: Episodes per level-set batch (bounds the memory of the arrival-time fields).
LEVEL_SET_CHUNK = 200


def flight_config(config: EnvConfig) -> EnvConfig:
    """``config`` with the sensors and reward of the ``default`` preset: what a reference is
    keyed on. Neither changes a flight (the guesses fly on the env's state, not its
    observations), so the ``paper`` and ``default`` presets share one reference."""
    canon = EnvConfig.preset("default")
    return config.model_copy(update={"sensors": canon.sensors, "reward": canon.reward})


def episode_key(flow_sha256: str, config: EnvConfig, ep: Episodes, solver: dict[str, Any]
                ) -> str:
    """Cache key of a reference: the record, the dynamics (:func:`flight_config`), the
    episodes and the solver settings."""
    h = hashlib.sha256()
    h.update(flow_sha256.encode())
    h.update(json.dumps(flight_config(config).model_dump(mode="json"), sort_keys=True).encode())
    h.update(json.dumps(solver, sort_keys=True).encode())
    for a in (ep.start, ep.target, ep.heading, ep.frame):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:24]


def lower_bounds(flow: FlowField, config: EnvConfig, ep: Episodes, *, stride: int = 2,
                 threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The level-set arrival time of each episode (inf beyond the horizon), and the
    level-set vehicle's optimal path (E, M, 2), sampled every half env step.

    The env caps the speed at the end of each RK4 step, so within a step of length h it may
    exceed the cap by up to ``accel_max * h``; and from the start its own speed is at most
    ``initial_speed + accel_max t``. The front flies the least of the two bounds."""
    core = EnvCore(1, flow, config)
    horizon = config.max_steps * core.dt
    h = core.dt / config.substeps
    t_lower, paths = [], []
    for lo in range(0, len(ep), LEVEL_SET_CHUNK):
        part = ep.take(np.arange(lo, min(lo + LEVEL_SET_CHUNK, len(ep))))
        t, p = optimal_paths(flow, part.start, part.target,
                             core.speed_cap + config.accel_max * h,
                             horizon * (1 + LOWER_MARGIN), step=path_step(core),
                             t0=core.times[part.frame], radius=config.target_radius,
                             time_mode=core.time_mode, stride=stride,
                             accel=config.accel_max, initial_speed=config.initial_speed,
                             threads=threads)
        t_lower.append(t)
        paths.append(p)
    M = max(p.shape[1] for p in paths)
    padded = np.full((len(ep), M, 2), np.nan)
    lo = 0
    for p in paths:
        padded[lo:lo + p.shape[0], :p.shape[1]] = p
        lo += p.shape[0]
    return np.concatenate(t_lower), padded


def path_step(core: EnvCore) -> float:
    """Sampling interval of the level-set paths: half an env step."""
    return 0.5 * core.dt


def classify(t_lower: np.ndarray, t_upper: np.ndarray, horizon: float) -> np.ndarray:
    """``feasible`` / ``infeasible`` / ``undecided`` per episode."""
    return np.where(np.isfinite(t_upper), "feasible",
                    np.where(t_lower > horizon * (1 + LOWER_MARGIN), "infeasible", "undecided"))


def baseline_guesses(flow: FlowField, config: EnvConfig, seed: int, episodes: int,
                     num_envs: int, ep: Episodes) -> list[np.ndarray]:
    """The ``straight`` and ``planner`` baselines' actions on the same episodes (checked to
    be the same draws)."""
    out = []
    for name in ("straight", "planner"):
        res = evaluate_baseline(name, flow, config, episodes, seed, num_envs)
        mine = Episodes.from_table(res.table)
        if not (np.array_equal(mine.start, ep.start) and np.array_equal(mine.frame, ep.frame)):
            raise UavflowError(f"the {name} baseline did not fly the evaluation's episodes")
        out.append(res.trajectories["action"])
    return out


def level_set_guess(flow: FlowField, config: EnvConfig, ep: Episodes, paths: np.ndarray
                    ) -> np.ndarray:
    """The level-set paths of :func:`lower_bounds` flown through the env: the controls."""
    return track_paths(flow, config, ep, paths, path_step(EnvCore(1, flow, config)))


def reference(flow: FlowField, config: EnvConfig, seed: int, episodes: int, num_envs: int,
              ep: Episodes, *, flow_sha256: str | None = None,
              cache: Path | None | bool = True, stride: int = 2, solver: Solver | None = None,
              threads: int | None = None) -> dict[str, np.ndarray]:
    """Both bounds and the class of each episode (see the module doc), cached; ``solver``
    defaults to :data:`SOLVER`."""
    if config.dynamics != "acceleration":
        raise UavflowError(f"the reference flies the acceleration dynamics only, not "
                           f"{config.dynamics!r} (the head_vel preset)")
    solver = solver or SOLVER
    path = cache_path(flow_sha256, config, ep, stride, solver, cache)
    if path is not None and path.is_file():
        return load(path)
    horizon = config.max_steps * EnvCore(1, flow, config).dt
    t_lower, paths = lower_bounds(flow, config, ep, stride=stride, threads=threads)
    guesses = [*baseline_guesses(flow, config, seed, episodes, num_envs, ep),
               level_set_guess(flow, config, ep, paths)]
    up = upper_bounds(flow, config, ep, guesses, solver)
    out = assemble(t_lower, up, horizon)
    if path is not None:
        store(path, out)
    return out


def with_pilot(ref: dict[str, np.ndarray], flow: FlowField, config: EnvConfig, ep: Episodes,
               actions: np.ndarray, *, flow_sha256: str | None = None,
               cache: Path | None | bool = True, stride: int = 2, solver: Solver | None = None
               ) -> dict[str, np.ndarray]:
    """``ref`` with a pilot's own flights (its actions (E, N, 2), NaN after each episode's
    end) as one more guess, optimised and replayed like the others; ``guess`` is then
    ``len(GUESSES)`` where it won. Cached per (reference, sha256 of the actions)."""
    solver = solver or SOLVER
    actions = np.asarray(actions, np.float32)
    digest = hashlib.sha256(np.ascontiguousarray(actions).tobytes()).hexdigest()[:16]
    path = cache_path(flow_sha256, config, ep, stride, solver, cache, pilot=digest)
    if path is not None and path.is_file():
        return load(path)
    horizon = config.max_steps * EnvCore(1, flow, config).dt
    up = upper_bounds(flow, config, ep, [actions], solver)
    win = np.isfinite(up["t_upper"]) & (up["t_upper"] < ref["t_upper"])
    merged = {"t_upper": np.where(win, up["t_upper"], ref["t_upper"]),
              "steps_upper": np.where(win, up["steps_upper"], ref["steps_upper"]),
              "controls": np.where(win[:, None, None], up["controls"], ref["controls"]),
              "guess": np.where(win, len(GUESSES), ref["guess"])}
    out = assemble(ref["t_lower"], merged, horizon)
    if path is not None:
        store(path, out)
    return out


def cache_path(flow_sha256: str | None, config: EnvConfig, ep: Episodes, stride: int,
               solver: Solver | None = None, cache: Path | None | bool = True,
               pilot: str | None = None) -> Path | None:
    """Where the reference of these episodes is cached (None: not cached); ``pilot``: the
    digest of a pilot's actions added as a guess."""
    solver = solver or SOLVER
    if not cache or not flow_sha256:
        return None
    if cache is True:
        from uavflow.flow.builtin import cache_dir

        cache = cache_dir() / "reference"
    settings = {"stride": stride, **dataclasses.asdict(solver), "guesses": list(GUESSES),
                "version": 3, **({"pilot": pilot} if pilot else {})}
    return Path(cache) / f"{episode_key(flow_sha256, config, ep, settings)}.npz"


def load(path: Path) -> dict[str, np.ndarray]:
    """A cached reference."""
    with np.load(path) as d:
        return {k: d[k] for k in d.files}


def store(path: Path, ref: dict[str, np.ndarray]) -> None:
    """Write a reference to its cache file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **ref)


def assemble(t_lower: np.ndarray, up: dict[str, np.ndarray], horizon: float
             ) -> dict[str, np.ndarray]:
    """A reference from the two bounds (what is cached)."""
    return {"t_lower": t_lower, "t_upper": up["t_upper"], "steps_upper": up["steps_upper"],
            "class": classify(t_lower, up["t_upper"], horizon).astype("U10"),
            "controls": up["controls"].astype(np.float32), "guess": up["guess"]}


def _stats(x: np.ndarray) -> dict[str, Any]:
    x = x[np.isfinite(x)]
    return {"n": int(x.size), "mean": float(x.mean()) if x.size else float("nan"),
            "median": float(np.median(x)) if x.size else float("nan")}


def proven_classes(ref: dict[str, np.ndarray], outcomes: list[np.ndarray]) -> np.ndarray:
    """The reference's classes with every success among ``outcomes`` (per-episode outcome
    arrays of flights of the same episodes, e.g. several agents') counted as proof of
    feasibility: the env is deterministic, so a success is a flight that reaches the target."""
    won = np.zeros(ref["class"].shape, bool)
    for outcome in outcomes:
        outcome = np.asarray(outcome)
        if outcome.shape != won.shape:
            raise UavflowError(f"{outcome.size} outcomes for a reference of {won.size} episodes")
        won |= outcome == "success"
    return np.where(won, "feasible", ref["class"])


def class_counts(cls: np.ndarray) -> dict[str, int]:
    """Episodes per class."""
    return {c: int(np.sum(cls == c)) for c in CLASSES}


def compare(ref: dict[str, np.ndarray], table: dict[str, np.ndarray]) -> dict[str, Any]:
    """The pilot's episodes against the reference: the class with its own successes
    counted as proof, failures split by class, and T_RL / T_upper (env steps) on the
    successes whose episode has a T_upper."""
    won = np.asarray(table["outcome"]) == "success"
    cls = proven_classes(ref, [table["outcome"]])
    has = won & (ref["steps_upper"] > 0)
    ratio = np.asarray(table["steps"])[has] / ref["steps_upper"][has]
    return {
        "episodes": int(cls.size),
        "classes": class_counts(cls),
        "reference_classes": class_counts(ref["class"]),
        "failures_by_class": {c: int(np.sum(~won & (cls == c))) for c in CLASSES},
        "t_rl_over_t_upper": _stats(ratio),
        "t_lower": _stats(ref["t_lower"]),
        "t_upper": _stats(ref["t_upper"]),
    }


def _result_parts(result: Any) -> tuple[dict[str, Any], Episodes, dict[str, np.ndarray],
                                         np.ndarray]:
    """(meta, episodes, outcome/steps table, actions) of an EvalResult or a result JSON."""
    if isinstance(result, str | os.PathLike):
        meta, traj = load_result(result), load_trajectories(result)
        ep = Episodes(np.asarray(traj["position"][:, 0, :2], float),
                      np.asarray(traj["target"][:, :2], float),
                      np.asarray(traj["heading"][:, 0], float),
                      np.asarray(traj["start_frame"], np.int64))
        table = {"outcome": np.asarray(traj["outcome"], str),
                 "steps": np.asarray(traj["length"], np.int64)}
        return meta, ep, table, traj["action"]
    return (result.meta, Episodes.from_table(result.table),
            {"outcome": result.table["outcome"], "steps": result.table["steps"]},
            result.trajectories["action"])


def episode_reference(result: Any, *, pilot_guess: bool = True,
                      cache: Path | None | bool = True, stride: int = 2,
                      solver: Solver | None = None, threads: int | None = None
                      ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], Episodes]:
    """The reference of an evaluation's episodes (an :class:`EvalResult` or the path of a
    result's JSON), without and with the pilot's own flights as a guess (the second is the
    first when ``pilot_guess`` is False), and the episodes."""
    solver = solver or SOLVER
    from uavflow.evaluate.evaluation import result_flow_path
    from uavflow.flow.dataset import open_flow
    from uavflow.flow.identity import file_key, record_key

    meta, ep, _, actions = _result_parts(result)
    if "start_volume" in meta["env"]:
        raise UavflowError("the reference bounds the 2D urban env only")
    if not meta["flow"]["path"]:
        raise UavflowError("the evaluation's flow has no file: its reference cannot be keyed")
    path = result_flow_path(meta["flow"])  # checked to be the record flown
    flow = open_flow(path)
    # Keyed by the record's content, so that a rebuilt cache keeps its references.
    sha = record_key(meta["flow"].get("digest"), meta["flow"].get("sha256")) or file_key(path)
    config = EnvConfig.model_validate(meta["env"])
    kw = {"flow_sha256": sha, "cache": cache, "stride": stride, "solver": solver}
    base = reference(flow, config, meta["seed"], meta["episodes"], meta["num_envs"], ep,
                     threads=threads, **kw)
    mine = with_pilot(base, flow, config, ep, actions, **kw) if pilot_guess else base
    return base, mine, ep


def reference_summary(result: Any, *, pilot_guess: bool = True,
                      cache: Path | None | bool = True, stride: int = 2,
                      solver: Solver | None = None, threads: int | None = None) -> dict[str, Any]:
    """The pilot of an evaluation (an :class:`EvalResult` or a result JSON path) against the
    reference of its episodes, as a plain JSON-ready dict: :func:`compare` against the
    reference with the pilot's flights as a guess (the tightest T_upper known), and under
    ``"pilot_free"`` against the one without (the same for every pilot on these episodes).
    """
    solver = solver or SOLVER
    base, mine, _ = episode_reference(result, pilot_guess=pilot_guess, cache=cache,
                                      stride=stride, solver=solver, threads=threads)
    _, _, table, _ = _result_parts(result)
    out = compare(mine, table)
    free = compare(base, table)
    out["pilot_free"] = {k: free[k] for k in ("reference_classes", "t_rl_over_t_upper",
                                              "t_upper")}
    out["guesses"] = [*GUESSES, *(["pilot"] if pilot_guess else [])]
    out["solver"] = {"stride": stride, **dataclasses.asdict(solver)}
    return out


class OptimalPilot:
    """Flies the reference's optimised controls open-loop, episode by episode in the
    runner's order (sub-env j flies episodes j, j + n, ...); zero controls where the
    optimiser certified nothing (the episode then fails as the open loop leads it)."""

    name = "optimal"
    speed = None

    def __init__(self, controls: np.ndarray) -> None:
        self.controls = np.asarray(controls, np.float32)
        self.n = 0
        self.k = np.zeros(0, np.int64)
        self.t = np.zeros(0, np.int64)

    def reset(self, num_envs: int) -> None:
        self.n = num_envs
        self.k = np.full(num_envs, -1, np.int64)
        self.t = np.zeros(num_envs, np.int64)

    def act(self, obs: np.ndarray, state: Any, episode_start: np.ndarray) -> Any:
        del obs, state
        start = np.asarray(episode_start, bool)
        self.k[start] += 1
        self.t[start] = 0
        e = self.k * self.n + np.arange(self.n)
        E, N = self.controls.shape[:2]
        ok = (e < E) & (self.t < N)
        a = np.zeros((self.n, 2), np.float32)
        a[ok] = self.controls[e[ok], self.t[ok]]
        self.t += 1
        return PilotOutput(a)

    def observe(self, reward: np.ndarray, terminated: np.ndarray, truncated: np.ndarray
                ) -> None:
        del reward, terminated, truncated


def optimal_pilot(flow: FlowField, config: EnvConfig, episodes: int, seed: int,
                  num_envs: int, **kwargs: Any) -> tuple[OptimalPilot, dict[str, np.ndarray]]:
    """The :class:`OptimalPilot` of an evaluation's episodes, and its reference (computed
    or read from the cache)."""
    from uavflow.flow.identity import file_key

    ep = Episodes.from_table(evaluate_baseline("straight", flow, config, episodes, seed,
                                               num_envs).table)
    sha = file_key(flow.path) if flow.path is not None else None
    ref = reference(flow, config, seed, episodes, num_envs, ep, flow_sha256=sha, **kwargs)
    return OptimalPilot(ref["controls"]), ref


def evaluate_optimal(flow: str | os.PathLike[str] | FlowField | None = None,
                     env_config: EnvConfig | None = None, episodes: int = DEFAULT_EPISODES,
                     seed: int = 0, num_envs: int = DEFAULT_ENVS,
                     run_dir: str | os.PathLike[str] | None = None, **kwargs: Any) -> EvalResult:
    """Fly the reference's optimised controls open-loop on an evaluation's episodes, as
    :func:`uavflow.evaluate.evaluation.evaluate_pilot` flies a baseline (recorded as baseline
    ``optimal``); ``kwargs`` go to :func:`reference`. The 2D urban env only."""
    if run_dir is not None and open_run(run_dir).config.env_kind == "urban3d":
        raise UavflowError(f"run {Path(run_dir).name} flies the 3D env: the optimal reference "
                           "does not fly it yet (straight and planner do)")

    def make(field: FlowField, config: EnvConfig, env: Any, episodes: int, seed: int,
             num_envs: int) -> OptimalPilot:
        if not isinstance(field, FlowField):
            raise UavflowError("the optimal reference plans on one record; a city family's "
                               "episodes fly several layouts (fly it on one layout's record)")
        return optimal_pilot(field, config, episodes, seed, num_envs, **kwargs)[0]

    return evaluate_pilot("optimal", make, flow, env_config, episodes, seed, num_envs, run_dir)


def flown_positions(flow: FlowField, config: EnvConfig, ep: Episodes,
                    ref: dict[str, np.ndarray]) -> np.ndarray:
    """Positions (E, N + 1, 2) of the reference's certified flights (the torch twin of the
    env's step), NaN after each entry step and for episodes without one."""
    import torch

    from uavflow.reference.trajopt import TorchDynamics

    with torch.no_grad():
        pos = TorchDynamics(flow, config).rollout(
            ep, torch.from_numpy(np.asarray(ref["controls"], np.float64))).numpy()
    k = np.asarray(ref["steps_upper"])
    pos[np.arange(pos.shape[1])[None, :] > k[:, None]] = np.nan
    pos[k == 0] = np.nan
    return pos
