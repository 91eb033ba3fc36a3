"""State, parameters and bookkeeping of N 3D urban-navigation environments.

:class:`EnvCore3D` is the 3D :class:`~uavflow.envs.core.EnvCore`: the same interface (the
single and the vector env classes of 2D drive it unchanged), its kernels those of
:mod:`uavflow.envs.kernel3d`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from uavflow.envs import kernel as K
from uavflow.envs import kernel3d as K3
from uavflow.envs.config import resolve_time_mode
from uavflow.envs.config3d import EnvConfig3D, Volume
from uavflow.envs.core import OVERRIDES, start_frame_range
from uavflow.envs.dynamics3d import flow_arrays3d
from uavflow.envs.reward import N_TERMS, TERMS, reward_params
from uavflow.envs.sensors3d import N_RAYS3D, ray_table
from uavflow.errors import ConfigError, UavflowError
from uavflow.flow.dataset import FlowField3D, open_flow3d

FlowLike3D = FlowField3D | str | os.PathLike[str] | None


def resolve_flow3d(flow: FlowLike3D) -> FlowField3D:
    """A FlowField3D from itself or a path (there is no built-in 3D record yet)."""
    if isinstance(flow, FlowField3D):
        return flow
    if flow is None:
        raise ConfigError("the 3D env needs a 3D flow record (flow=PATH); make one with "
                          "`uavflow flow generate urban3d`")
    return open_flow3d(flow)


def _volume_hits_boxes(vol: Volume, boxes: np.ndarray) -> bool:
    lo = np.array([vol.x[0], vol.y[0], vol.z[0]])
    hi = np.array([vol.x[1], vol.y[1], vol.z[1]])
    return bool(np.any(np.all((lo <= boxes[:, 1::2]) & (boxes[:, 0::2] <= hi), axis=1)))


class EnvCore3D:
    """N 3D urban-navigation environments: packed parameters, state arrays, kernel calls."""

    def __init__(self, num_envs: int, flow: FlowLike3D,
                 config: EnvConfig3D | dict | str | None):
        if num_envs < 1:
            raise ConfigError(f"num_envs must be >= 1, got {num_envs}")
        self.n = int(num_envs)
        self.flow = f = resolve_flow3d(flow)
        self.config = cfg = EnvConfig3D.load(config)
        bounds = f.bounds
        self.boxes = np.ascontiguousarray(f.obstacles, dtype=np.float64).reshape(-1, 6)
        for name, vol in (("start_volume", cfg.start_volume), ("target_volume",
                                                               cfg.target_volume)):
            box = (*vol.x, *vol.y, *vol.z)
            if not all(bounds[2 * a] <= box[2 * a] and box[2 * a + 1] <= bounds[2 * a + 1]
                       for a in range(3)) or not box[2] > bounds[2]:
                raise ConfigError(f"{name} {vol.x} x {vol.y} x {vol.z} is not inside the flow "
                                  f"domain {bounds[0:2]} x {bounds[2:4]} x {bounds[4:6]} "
                                  "above the ground")
            if _volume_hits_boxes(vol, self.boxes):
                raise ConfigError(f"{name} {vol.x} x {vol.y} x {vol.z} overlaps a building")
        self.dt = cfg.dt if cfg.dt is not None else f.dt
        if not self.dt > 0:
            raise ConfigError("the flow has a single frame, so set the env's dt explicitly")
        self.flow_speed = cfg.flow_speed if cfg.flow_speed is not None else f.v_ref
        self.speed_cap = cfg.speed_cap if cfg.speed_cap is not None else (
            cfg.speed_cap_factor * self.flow_speed)
        self.vertical_speed_cap = (cfg.vertical_speed_cap if cfg.vertical_speed_cap is not None
                                   else cfg.vertical_speed_cap_factor * self.flow_speed)
        if cfg.body is None and not (self.speed_cap > 0 and self.vertical_speed_cap > 0):
            raise ConfigError("the flow is still (v_ref = 0), so set the env's speed_cap and "
                              "vertical_speed_cap")
        periodic_time = bool(int(f.attrs.get("periodic_time", 0)))
        self.time_mode = resolve_time_mode(cfg.time_mode, periodic_time)
        self.start_frames = f0, f1 = start_frame_range(cfg.max_steps, self.dt, cfg.start_frames,
                                                       f.nt, f.dt, self.time_mode)

        p = np.zeros(K3.P_SIZE)
        p[[K3.P_DT, K3.P_SUB, K3.P_MAX_STEPS]] = self.dt, cfg.substeps, cfg.max_steps
        p[[K3.P_AMAX, K3.P_WMAX, K3.P_AYMAX]] = (cfg.accel_max, cfg.angular_accel_max,
                                                 cfg.vertical_accel_max)
        p[[K3.P_CAP, K3.P_VCAP]] = self.speed_cap, self.vertical_speed_cap
        p[[K3.P_RADIUS, K3.P_RANGE, K3.P_GROUND]] = (cfg.target_radius, cfg.sensors.range,
                                                     float(cfg.sensors.ground))
        p[K3.P_XMIN:K3.P_ZMAX + 1] = bounds
        p[K3.P_SX0:K3.P_SZ1 + 1] = (*cfg.start_volume.x, *cfg.start_volume.y,
                                    *cfg.start_volume.z)
        p[K3.P_TX0:K3.P_TZ1 + 1] = (*cfg.target_volume.x, *cfg.target_volume.y,
                                    *cfg.target_volume.z)
        p[[K3.P_H0, K3.P_H1, K3.P_V0, K3.P_F0, K3.P_F1]] = (*cfg.heading_range,
                                                            cfg.initial_speed, f0, f1)
        p[K3.P_MOTION] = float(cfg.sensors.motion)
        if cfg.body is not None:
            p[K3.P_KAPPA] = cfg.body.kappa
            p[[K3.P_CAP, K3.P_VCAP]] = np.inf
        self.params = p
        self.rparams = reward_params(cfg.reward)
        self.table = ray_table(cfg.sensors.incline)
        self.times = np.ascontiguousarray(f.time, dtype=np.float64)
        self.uvw, self.grid = flow_arrays3d(f, self.time_mode)

        amax = (cfg.accel_max, cfg.angular_accel_max, cfg.vertical_accel_max)
        self.action_space = spaces.Box(low=-np.array(amax, np.float32),
                                       high=np.array(amax, np.float32), dtype=np.float32)
        # As in 2D: bounds from the config and the geometry only; what the flow can add
        # (distance after a last step out of the domain, ground velocity) is unbounded.
        big = float(np.finfo(np.float32).max)
        rng = cfg.sensors.range
        low = np.array([-math.pi, -math.pi, -math.pi / 2, 0.0] + [0.0] * N_RAYS3D, np.float32)
        high = np.array([math.pi, math.pi, math.pi / 2, big] + [rng] * N_RAYS3D, np.float32)
        if cfg.sensors.motion:
            air = max(self.speed_cap, cfg.initial_speed) * 1.01
            vert = self.vertical_speed_cap * 1.01
            if cfg.body is not None:  # no caps: the airspeed depends on the flow too
                air = vert = big
            omega = cfg.angular_accel_max * cfg.max_steps * self.dt * 1.01
            m = np.array([air, air, vert, big, big, big, omega], np.float32)
            low, high = np.concatenate([low, -m]), np.concatenate([high, m])
        self.observation_space = spaces.Box(low=low, high=high, dtype=np.float32)

        n = self.n
        self.fs = np.zeros((n, K3.F_SIZE))
        self.ist = np.zeros((n, K.I_SIZE), dtype=np.int64)
        self.ist[:, K.I_DONE] = 1
        self.seeds = np.zeros(n, dtype=np.uint64)
        self.seeded = False
        self.obs = np.zeros((n, self.observation_space.shape[0]), dtype=np.float32)
        self.rew = np.zeros(n)
        self.terminated = np.zeros(n, dtype=bool)
        self.truncated = np.zeros(n, dtype=bool)
        self.ended = np.zeros(n, dtype=bool)
        self.reset_now = np.zeros(n, dtype=bool)
        self.terms = np.zeros((n, N_TERMS))

    def _kernel_args(self) -> tuple:
        return (self.params, self.times, self.uvw, self.grid, self.boxes, self.table, self.obs)

    # -- episodes ---------------------------------------------------------------
    def reset(self, mask: np.ndarray, seeds: Sequence[int] | None,
              overrides: Mapping[str, Any] | None = None) -> None:
        """New episodes where ``mask`` (as :meth:`EnvCore.reset`; overrides ``start`` and
        ``target`` are (x, y, z))."""
        idx = np.flatnonzero(mask)
        unknown = set(overrides or {}) - set(OVERRIDES)
        if unknown:
            raise UavflowError(f"unknown reset option(s) {sorted(unknown)}; "
                               f"known: {list(OVERRIDES)} (and reset_mask for the vector env)")
        if seeds is not None:
            self.seeds[idx] = [K.seed_to_u64(s) for s in seeds]
            self.ist[idx, K.I_EPISODE] = 0
        else:
            self.ist[idx, K.I_EPISODE] += 1
        K3.reset_envs3d(mask, True, self.fs, self.ist, self.seeds, *self._kernel_args())
        if overrides:
            self._override(idx, overrides)
            K3.reset_envs3d(mask, False, self.fs, self.ist, self.seeds, *self._kernel_args())

    def _override(self, idx: np.ndarray, overrides: Mapping[str, Any]) -> None:
        m = idx.size
        for key, cols in (("start", [K3.F_X, K3.F_Y, K3.F_Z]),
                          ("target", [K3.F_TX, K3.F_TY, K3.F_TZ])):
            if key in overrides:
                xyz = np.broadcast_to(np.asarray(overrides[key], float), (m, 3))
                b = np.asarray(self.flow.bounds).reshape(3, 2)
                if np.any((xyz < b[:, 0]) | (xyz > b[:, 1])):
                    raise UavflowError("start and target must lie inside the flow domain")
                self.fs[np.ix_(idx, cols)] = xyz
        if "heading" in overrides:
            psi = np.broadcast_to(np.asarray(overrides["heading"], float), (m,))
            v0 = self.config.initial_speed
            self.fs[idx, K3.F_PSI] = (psi + np.pi) % (2 * np.pi) - np.pi
            self.fs[idx, K3.F_VX], self.fs[idx, K3.F_VZ] = v0 * np.cos(psi), v0 * np.sin(psi)
        if "frame" in overrides:
            fr = np.broadcast_to(np.asarray(overrides["frame"], np.int64), (m,))
            if np.any((fr < 0) | (fr >= self.flow.nt)):
                raise UavflowError(f"frame must be in [0, {self.flow.nt})")
            self.ist[idx, K.I_FRAME] = fr
            self.fs[idx, K3.F_T] = self.times[fr]

    def step(self, actions: np.ndarray) -> None:
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.n, 3):
            a = a.reshape(self.n, 3)
        if not np.isfinite(a).all():
            raise UavflowError("actions must be finite (got NaN or inf)")
        K3.step_envs3d(a, self.fs, self.ist, self.seeds, self.params, self.rparams, self.times,
                       self.uvw, self.grid, self.boxes, self.table, self.obs, self.rew,
                       self.terminated, self.truncated, self.ended, self.reset_now, self.terms)

    # -- facts for infos -----------------------------------------------------------
    def episode_stats(self) -> dict[str, np.ndarray]:
        """Per-env statistics of the current (or just ended) episode."""
        return {
            "outcome": self.ist[:, K.I_OUTCOME].astype(np.int8),
            "episode_return": self.fs[:, K3.F_RET].copy(),
            "episode_length": self.ist[:, K.I_STEPS].copy(),
            "energy": self.fs[:, K3.F_ENERGY].copy(),
            "path_length": self.fs[:, K3.F_PATH].copy(),
            "flight_time": self.ist[:, K.I_STEPS] * self.dt,
        }

    def start_facts(self) -> dict[str, np.ndarray]:
        """How each env's current episode started (its draws)."""
        return {
            "episode_index": self.ist[:, K.I_EPISODE].copy(),
            "start_frame": self.ist[:, K.I_FRAME].copy(),
            "start": self.fs[:, [K3.F_X, K3.F_Y, K3.F_Z]].copy(),
            "target": self.fs[:, [K3.F_TX, K3.F_TY, K3.F_TZ]].copy(),
        }

    def reward_terms(self) -> dict[str, np.ndarray]:
        return {name: self.terms[:, k].copy() for k, name in enumerate(TERMS)}
