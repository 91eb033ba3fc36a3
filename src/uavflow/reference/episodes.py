"""Per-episode reference of an evaluation: both bounds and the feasibility class, cached.

For an evaluation's episodes (fixed by its flow record, env config, seed and sub-envs):

- ``t_lower``: the level-set arrival time (:mod:`uavflow.reference.level_set`) from the
  episode's start snapshot of a vehicle whose own speed is bounded by the env's cap (plus
  its within-step overshoot) and by what the acceleration limit allows from the initial
  speed: a bound without turn-rate limits or the thrust's direction along the heading;
- ``t_upper`` / ``steps_upper``: the fastest open-loop flight that the trajectory optimiser
  (:mod:`uavflow.reference.trajopt`) found from the ``straight`` and ``planner`` baselines'
  own flights of the same episodes, replayed successfully through the real env (inf / 0
  without one);
- ``class``: ``feasible`` when such a replay succeeded, ``infeasible`` when the front cannot
  reach the target within the horizon (with the margin :data:`LOWER_MARGIN` for the scheme's
  error, which overestimates arrival times by at most ~1 % in the tests), else
  ``undecided``.

The reference does not depend on the pilot being evaluated, so it is cached once per
(flow record sha256, env config, episode set) under ``<uavflow cache>/reference/``.
:func:`compare` adds the pilot: its successes certify their episodes feasible too (the env
is deterministic), and T_RL / T_upper is reported in env steps (both flights end on the
step whose segment enters the target disc).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from uavflow.envs.config import EnvConfig
from uavflow.envs.core import EnvCore
from uavflow.errors import UavflowError
from uavflow.flow.dataset import FlowField
from uavflow.io import atomic_path
from uavflow.reference.level_set import reach_times
from uavflow.reference.trajopt import Episodes, upper_bounds

CLASSES = ("feasible", "infeasible", "undecided")
#: Relative margin on the horizon before the level-set time counts as infeasible.
LOWER_MARGIN = 0.05
GUESSES = ("straight", "planner")


def episode_key(flow_sha256: str, config: EnvConfig, ep: Episodes, solver: dict[str, Any]
                ) -> str:
    """Cache key of a reference: the record, the dynamics, the episodes and the solver
    settings."""
    h = hashlib.sha256()
    h.update(flow_sha256.encode())
    h.update(json.dumps(config.model_dump(mode="json"), sort_keys=True).encode())
    h.update(json.dumps(solver, sort_keys=True).encode())
    for a in (ep.start, ep.target, ep.heading, ep.frame):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:24]


def lower_bounds(flow: FlowField, config: EnvConfig, ep: Episodes, *, stride: int = 2,
                 threads: int | None = None) -> np.ndarray:
    """The level-set arrival time of each episode (inf beyond the horizon).

    The env caps the speed at the end of each RK4 step, so within a step of length h it may
    exceed the cap by up to ``accel_max * h``; and from the start its own speed is at most
    ``initial_speed + accel_max t``. The front flies the least of the two bounds."""
    core = EnvCore(1, flow, config)
    horizon = config.max_steps * core.dt
    h = core.dt / config.substeps
    return reach_times(flow, ep.start, ep.target, core.speed_cap + config.accel_max * h,
                       horizon * (1 + LOWER_MARGIN), t0=core.times[ep.frame],
                       radius=config.target_radius, time_mode=core.time_mode, stride=stride,
                       accel=config.accel_max, initial_speed=config.initial_speed,
                       threads=threads)


def classify(t_lower: np.ndarray, t_upper: np.ndarray, horizon: float) -> np.ndarray:
    """``feasible`` / ``infeasible`` / ``undecided`` per episode."""
    return np.where(np.isfinite(t_upper), "feasible",
                    np.where(t_lower > horizon * (1 + LOWER_MARGIN), "infeasible", "undecided"))


def baseline_guesses(flow: FlowField, config: EnvConfig, seed: int, episodes: int,
                     num_envs: int, ep: Episodes) -> list[np.ndarray]:
    """The baselines' actions on the same episodes (checked to be the same draws)."""
    from uavflow.evaluate.evaluation import evaluate_baseline

    out = []
    for name in GUESSES:
        res = evaluate_baseline(name, flow, config, episodes, seed, num_envs)
        mine = Episodes.from_table(res.table)
        if not (np.array_equal(mine.start, ep.start) and np.array_equal(mine.frame, ep.frame)):
            raise UavflowError(f"the {name} baseline did not fly the evaluation's episodes")
        out.append(res.trajectories["action"])
    return out


def reference(flow: FlowField, config: EnvConfig, seed: int, episodes: int, num_envs: int,
              ep: Episodes, *, flow_sha256: str | None = None,
              cache: Path | None | bool = True, stride: int = 2, iterations: int = 100,
              threads: int | None = None) -> dict[str, np.ndarray]:
    """Both bounds and the class of each episode (see the module doc), cached."""
    path = cache_path(flow_sha256, config, ep, stride, iterations, cache)
    if path is not None and path.is_file():
        with np.load(path) as d:
            return {k: d[k] for k in d.files}
    core = EnvCore(1, flow, config)
    horizon = config.max_steps * core.dt
    t_lower = lower_bounds(flow, config, ep, stride=stride, threads=threads)
    guesses = baseline_guesses(flow, config, seed, episodes, num_envs, ep)
    up = upper_bounds(flow, config, ep, guesses, iterations=iterations)
    out = assemble(t_lower, up, horizon)
    if path is not None:
        store(path, out)
    return out


def cache_path(flow_sha256: str | None, config: EnvConfig, ep: Episodes, stride: int,
               iterations: int, cache: Path | None | bool = True) -> Path | None:
    """Where the reference of these episodes is cached (None: not cached)."""
    if not cache or not flow_sha256:
        return None
    if cache is True:
        from uavflow.flow.builtin import cache_dir

        cache = cache_dir() / "reference"
    solver = {"stride": stride, "iterations": iterations, "guesses": list(GUESSES),
              "version": 2}
    return Path(cache) / f"{episode_key(flow_sha256, config, ep, solver)}.npz"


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


def compare(ref: dict[str, np.ndarray], table: dict[str, np.ndarray]) -> dict[str, Any]:
    """The pilot's episodes against the reference: the class with its own successes
    counted as proof, failures split by class, and T_RL / T_upper (env steps) on the
    successes whose episode has a T_upper."""
    won = np.asarray(table["outcome"]) == "success"
    cls = np.where(won, "feasible", ref["class"])
    n = cls.size
    has = won & (ref["steps_upper"] > 0)
    ratio = np.asarray(table["steps"])[has] / ref["steps_upper"][has]
    fails = {c: int(np.sum(~won & (cls == c))) for c in CLASSES}
    return {
        "episodes": n,
        "classes": {c: int(np.sum(cls == c)) for c in CLASSES},
        "reference_classes": {c: int(np.sum(ref["class"] == c)) for c in CLASSES},
        "failures_by_class": fails,
        "t_rl_over_t_upper": {"n": int(has.sum()),
                              "mean": float(ratio.mean()) if ratio.size else float("nan"),
                              "median": float(np.median(ratio)) if ratio.size else float("nan")},
        "t_lower_mean": float(np.mean(ref["t_lower"][np.isfinite(ref["t_lower"])])),
    }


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
        from uavflow.evaluate.pilots import PilotOutput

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
    from uavflow.evaluate.evaluation import evaluate_baseline
    from uavflow.io import sha256_file

    ep = Episodes.from_table(evaluate_baseline("straight", flow, config, episodes, seed,
                                               num_envs).table)
    sha = sha256_file(flow.path) if flow.path is not None else None
    ref = reference(flow, config, seed, episodes, num_envs, ep, flow_sha256=sha, **kwargs)
    return OptimalPilot(ref["controls"]), ref
