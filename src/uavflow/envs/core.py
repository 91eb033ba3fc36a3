"""State, parameters and bookkeeping shared by the single and the vector urban env.

:class:`EnvCore` resolves the flow and the config, checks them against each
other, packs them into the vectors the kernels read, holds the state of N
environments and turns kernel output into Gymnasium-style infos. Both
:class:`~uavflow.envs.urban.UrbanFlowEnv` (N = 1) and
:class:`~uavflow.envs.vector.UrbanFlowVectorEnv` are thin layers over it. The 2D core may
fly over several layouts (:mod:`uavflow.envs.layouts`), one drawn per episode.
"""

from __future__ import annotations

import math
import os
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from uavflow.envs import kernel as K
from uavflow.envs.config import Area, EnvConfig, resolve_time_mode
from uavflow.envs.config3d import EnvConfig3D
from uavflow.envs.dynamics import flow_arrays, stacked_flow_arrays
from uavflow.envs.layouts import (
    EnvLayout,
    FamilyFlow,
    check_budget,
    check_shared_grid,
    is_manifest,
    named_layouts,
)
from uavflow.envs.reward import N_TERMS, TERMS, reward_params
from uavflow.envs.sensors import N_RAYS, ray_layout
from uavflow.errors import ConfigError, UavflowError
from uavflow.flow.dataset import FlowField, FlowField3D, open_flow

FlowLike = FlowField | str | os.PathLike[str] | None
#: What the 2D env flies: one record (:data:`FlowLike`) or a sequence of layouts.
LayoutsLike = FlowLike | Sequence[EnvLayout | FlowField]
#: The episode overrides of ``reset(options=...)`` (the 3D env has all but ``layout``).
OVERRIDES = ("start", "target", "heading", "frame", "layout")


def resolve_flow(flow: FlowLike) -> FlowField:
    """A FlowField from itself, a path, or None (the built-in training flow)."""
    if isinstance(flow, FlowField):
        return flow
    if flow is None:
        from uavflow.flow.builtin import default_flow_path

        flow = default_flow_path("train")
    return open_flow(flow)


def resolve_layouts(flow: LayoutsLike) -> tuple[tuple[EnvLayout, ...], bool]:
    """The layouts an env flies, and whether they were given as layouts (a sequence) rather
    than as one record (its one layout is then named after the record). A family manifest's
    path flies its training layouts on their training records (:class:`FamilyFlow`)."""
    if isinstance(flow, str | os.PathLike) and is_manifest(flow):
        flow = FamilyFlow(flow)
    if isinstance(flow, Sequence) and not isinstance(flow, str):
        return named_layouts(flow), True
    f = resolve_flow(flow)
    return (EnvLayout(f, name=f.path.stem if f.path is not None else "flow"),), False


def _area_hits_shapes(area: Area, rects: np.ndarray, circles: np.ndarray) -> bool:
    (x0, x1), (y0, y1) = area.x, area.y
    for xmin, xmax, ymin, ymax in rects:
        if x0 <= xmax and xmin <= x1 and y0 <= ymax and ymin <= y1:
            return True
    for xc, yc, r in circles:
        px, py = min(max(xc, x0), x1), min(max(yc, y0), y1)
        if (px - xc) ** 2 + (py - yc) ** 2 <= r * r:
            return True
    return False


def start_frame_range(max_steps: int, dt: float, start_frames: tuple[int, int] | None,
                      nt: int, frame_dt: float, time_mode: str) -> tuple[int, int]:
    """The half-open range of start frames: every episode lies wholly inside the record
    unless it wraps around a record periodic in time (shared by the 2D and 3D envs)."""
    span = 0 if nt == 1 else math.ceil(max_steps * dt / frame_dt - 1e-9)
    last = nt if time_mode == "wrap" or nt == 1 else nt - span
    if last < 1:
        raise ConfigError(f"an episode spans {span} frames ({max_steps} steps of "
                          f"{dt:g}), more than the record's {nt}")
    f0, f1 = start_frames if start_frames is not None else (0, last)
    if f1 > last:
        raise ConfigError(f"start_frames {start_frames}: an episode from frame "
                          f"{f1 - 1} would run past the record's last frame {nt - 1} "
                          f"(it spans {span} frames); the largest end is {last}")
    return f0, f1


class CoreBase(ABC):
    """What the 2D and the 3D cores share: the state arrays, episode resets, the step's
    action checks and the infos. A subclass sets the float-state columns below, packs its
    parameters and calls its kernels in :meth:`_reset_kernel` and :meth:`_step_kernel`."""

    n: int
    dt: float
    flow: FlowField | FlowField3D
    config: EnvConfig | EnvConfig3D
    times: np.ndarray
    action_space: spaces.Box
    observation_space: spaces.Box
    #: Float-state columns: time, return (energy and path follow it), position, target,
    #: heading, and the velocity components along (cos, sin) of the heading.
    col_t: int
    col_ret: int
    col_pos: list[int]
    col_target: list[int]
    col_heading: int
    col_heading_velocity: tuple[int, int]
    #: The reset overrides this core knows (:data:`OVERRIDES`).
    overrides: tuple[str, ...] = ("start", "target", "heading", "frame")

    def _resolve_scales(self, cfg: EnvConfig | EnvConfig3D, f: FlowField | FlowField3D,
                        others: Sequence[FlowField] = ()) -> None:
        """The agent step, the reference flow speed and the (horizontal) speed cap: the
        config's, else the record's (the largest v_ref of ``f`` and the ``others``)."""
        self.dt = cfg.dt if cfg.dt is not None else f.dt
        if not self.dt > 0:
            raise ConfigError("the flow has a single frame, so set the env's dt explicitly")
        self.flow_speed = cfg.flow_speed if cfg.flow_speed is not None else max(
            [f.v_ref, *(o.v_ref for o in others)])
        self.speed_cap = cfg.speed_cap if cfg.speed_cap is not None else (
            cfg.speed_cap_factor * self.flow_speed)

    def _alloc_state(self, f_size: int, obs_size: int) -> None:
        n = self.n
        self.fs = np.zeros((n, f_size))
        self.ist = np.zeros((n, K.I_SIZE), dtype=np.int64)
        self.ist[:, K.I_DONE] = 1
        self.seeds = np.zeros(n, dtype=np.uint64)
        self.seeded = False
        self.obs = np.zeros((n, obs_size), dtype=np.float32)
        self.rew = np.zeros(n)
        self.terminated = np.zeros(n, dtype=bool)
        self.truncated = np.zeros(n, dtype=bool)
        self.ended = np.zeros(n, dtype=bool)
        self.reset_now = np.zeros(n, dtype=bool)
        self.terms = np.zeros((n, N_TERMS))

    @abstractmethod
    def _reset_kernel(self, mask: np.ndarray, draw: bool) -> None:
        """Start (``draw``) or restate the episodes where ``mask``."""

    @abstractmethod
    def _step_kernel(self, actions: np.ndarray) -> None:
        """One kernel step of every env on the checked actions."""

    def _draw(self, mask: np.ndarray, idx: np.ndarray, overrides: Mapping[str, Any]) -> None:
        """Draw new episodes where ``mask`` (``idx``); a subclass may fix draws first."""
        self._reset_kernel(mask, True)

    # -- episodes ---------------------------------------------------------------
    def reset(self, mask: np.ndarray, seeds: Sequence[int] | None,
              overrides: Mapping[str, Any] | None = None) -> None:
        """New episodes where ``mask``: with ``seeds`` (one per masked env) they restart
        their streams at episode 0, else each moves on to its next episode; ``overrides``
        (:attr:`overrides`) then fix parts of them."""
        idx = np.flatnonzero(mask)
        unknown = set(overrides or {}) - set(self.overrides)
        if unknown:
            raise UavflowError(f"unknown reset option(s) {sorted(unknown)}; known: "
                               f"{list(self.overrides)} (and reset_mask for the vector env)")
        if seeds is not None:
            self.seeds[idx] = [K.seed_to_u64(s) for s in seeds]
            self.ist[idx, K.I_EPISODE] = 0
        else:
            self.ist[idx, K.I_EPISODE] += 1
        self._draw(mask, idx, overrides or {})
        if set(overrides or {}) - {"layout"}:
            self._override(idx, overrides)
            self._reset_kernel(mask, False)

    def _override(self, idx: np.ndarray, overrides: Mapping[str, Any]) -> None:
        """Apply the reset overrides to the envs ``idx``: ``start`` and ``target`` positions
        (inside the domain), ``heading`` (the initial speed along it) and ``frame``."""
        m, dim = idx.size, len(self.col_pos)
        box = np.asarray(self.flow.bounds).reshape(dim, 2)
        for key, cols in (("start", self.col_pos), ("target", self.col_target)):
            if key in overrides:
                pts = np.broadcast_to(np.asarray(overrides[key], float), (m, dim))
                if np.any((pts < box[:, 0]) | (pts > box[:, 1])):
                    raise UavflowError("start and target must lie inside the flow domain")
                self.fs[np.ix_(idx, cols)] = pts
        if "heading" in overrides:
            th = np.broadcast_to(np.asarray(overrides["heading"], float), (m,))
            v0 = self.config.initial_speed
            (vx, vh), col_h = self.col_heading_velocity, self.col_heading
            self.fs[idx, col_h] = (th + np.pi) % (2 * np.pi) - np.pi
            self.fs[idx, vx], self.fs[idx, vh] = v0 * np.cos(th), v0 * np.sin(th)
        if "frame" in overrides:
            fr = np.broadcast_to(np.asarray(overrides["frame"], np.int64), (m,))
            if np.any((fr < 0) | (fr >= self.flow.nt)):
                raise UavflowError(f"frame must be in [0, {self.flow.nt})")
            self.ist[idx, K.I_FRAME] = fr
            self.fs[idx, self.col_t] = self.times[fr]

    def step(self, actions: np.ndarray) -> None:
        """One step of every env; ``actions`` (N, action dim), clipped by the kernel."""
        a = np.asarray(actions, dtype=np.float64)
        shape = (self.n, self.action_space.shape[0])
        if a.shape != shape:
            a = a.reshape(shape)
        if not np.isfinite(a).all():
            raise UavflowError("actions must be finite (got NaN or inf)")
        self._step_kernel(a)

    # -- facts for infos -----------------------------------------------------------
    def episode_stats(self) -> dict[str, np.ndarray]:
        """Per-env statistics of the current (or just ended) episode."""
        return {
            "outcome": self.ist[:, K.I_OUTCOME].astype(np.int8),
            "episode_return": self.fs[:, self.col_ret].copy(),
            "episode_length": self.ist[:, K.I_STEPS].copy(),
            "energy": self.fs[:, self.col_ret + 1].copy(),
            "path_length": self.fs[:, self.col_ret + 2].copy(),
            "flight_time": self.ist[:, K.I_STEPS] * self.dt,
        }

    def start_facts(self) -> dict[str, np.ndarray]:
        """How each env's current episode started (its draws)."""
        return {
            "episode_index": self.ist[:, K.I_EPISODE].copy(),
            "start_frame": self.ist[:, K.I_FRAME].copy(),
            "start": self.fs[:, self.col_pos].copy(),
            "target": self.fs[:, self.col_target].copy(),
        }

    def reward_terms(self) -> dict[str, np.ndarray]:
        return {name: self.terms[:, k].copy() for k, name in enumerate(TERMS)}


class EnvCore(CoreBase):
    """N urban-navigation environments: packed parameters, state arrays, kernel calls.

    ``flow`` is one record (a FlowField, a path, None for the built-in one) or a sequence of
    layouts (:class:`~uavflow.envs.layouts.EnvLayout`, or records), one drawn uniformly per
    episode; ``max_flow_bytes`` bounds the packed velocity of several layouts
    (:func:`~uavflow.envs.layouts.check_budget`). With several, :attr:`flow`, :attr:`uv`,
    :attr:`grid`, :attr:`rects` and :attr:`circles` are the first layout's; the kernels read
    the stacked ``uvs``, ``grids``, ``rects_l``, ``circles_l``, ``counts`` and ``areas``."""

    col_t, col_ret = K.F_T, K.F_RET
    col_pos, col_target = [K.F_X, K.F_Y], [K.F_TX, K.F_TY]
    col_heading, col_heading_velocity = K.F_TH, (K.F_VX, K.F_VY)
    overrides = OVERRIDES

    def __init__(self, num_envs: int, flow: LayoutsLike, config: EnvConfig | dict | str | None,
                 max_flow_bytes: int | None = None):
        if num_envs < 1:
            raise ConfigError(f"num_envs must be >= 1, got {num_envs}")
        self.n = int(num_envs)
        self.layouts, named = resolve_layouts(flow)
        self.flows = tuple(lay.flow for lay in self.layouts)
        #: The layouts' names, by the index that infos report as ``layout``.
        self.layout_names = tuple(lay.name for lay in self.layouts)
        self.flow = f = self.flows[0]
        self.config = cfg = EnvConfig.load(config)
        check_shared_grid(self.layouts)
        check_budget(self.layouts, max_flow_bytes)
        xmin, xmax, ymin, ymax = f.bounds
        shapes = [(np.ascontiguousarray(g.obstacles, dtype=np.float64).reshape(-1, 4),
                   np.ascontiguousarray(g.circles, dtype=np.float64).reshape(-1, 3))
                  for g in self.flows]
        self.rects, self.circles = shapes[0]
        self.areas = np.zeros((len(self.layouts), K.AREA_SIZE))
        for k, (lay, (rects, circles)) in enumerate(zip(self.layouts, shapes, strict=True)):
            where = f" (layout {lay.name!r})" if named else ""
            start = cfg.start_area if lay.start_area is None else lay.start_area
            target = cfg.target_area if lay.target_area is None else lay.target_area
            for name, area in (("start_area", start), ("target_area", target)):
                if not (xmin <= area.x[0] and area.x[1] <= xmax and ymin <= area.y[0]
                        and area.y[1] <= ymax):
                    raise ConfigError(f"{name} {area.x} x {area.y}{where} is not inside the "
                                      f"flow domain [{xmin:g}, {xmax:g}] x [{ymin:g}, {ymax:g}]")
                if _area_hits_shapes(area, rects, circles):
                    raise ConfigError(f"{name} {area.x} x {area.y}{where} overlaps a building")
            self.areas[k] = (*start.x, *start.y, *target.x, *target.y)
        self.counts = np.array([[r.shape[0], c.shape[0]] for r, c in shapes], np.int64)
        self.rects_l = _padded([r for r, _ in shapes], 4)
        self.circles_l = _padded([c for _, c in shapes], 3)
        self._resolve_scales(cfg, f, self.flows[1:])
        kin = cfg.dynamics == "heading_speed"
        if not kin and not self.speed_cap > 0:
            raise ConfigError("the flow is still (v_ref = 0), so set the env's speed_cap")
        self.time_mode = resolve_time_mode(cfg.time_mode, f.periodic_time)
        self.start_frames = f0, f1 = self._start_frames(cfg, f)

        p = np.zeros(K.P_SIZE)
        p[[K.P_DT, K.P_SUB, K.P_MAX_STEPS, K.P_AMAX, K.P_WMAX, K.P_CAP]] = (
            self.dt, cfg.substeps, cfg.max_steps, cfg.accel_max, cfg.angular_accel_max,
            self.speed_cap)
        p[[K.P_RADIUS, K.P_RANGE, K.P_GROUND]] = (cfg.target_radius, cfg.sensors.range,
                                                  float(cfg.sensors.ground))
        p[[K.P_XMIN, K.P_XMAX, K.P_YMIN, K.P_YMAX]] = xmin, xmax, ymin, ymax
        p[[K.P_H0, K.P_H1, K.P_V0, K.P_F0, K.P_F1]] = (*cfg.heading_range, cfg.initial_speed,
                                                       f0, f1)
        p[K.P_MOTION] = float(cfg.sensors.motion)
        p[[K.P_KIN, K.P_VMAX, K.P_CLIP, K.P_FROZEN]] = (
            float(kin), cfg.airspeed_max, float(cfg.clip_actions),
            float(cfg.flow_in_step == "frozen"))
        p[[K.P_END_POINT, K.P_ANNULUS, K.P_MARGIN, K.P_BEARING_ABS]] = (
            float(cfg.outcomes == "end_point"), float(cfg.target_region == "annulus"),
            cfg.annulus_margin, float(cfg.sensors.bearing == "absolute"))
        self.params = p
        #: The rays' relative angles and directions, rows K.RC_COS, K.RC_SIN, K.RC_ANGLE.
        self.ray_angles, cs = ray_layout(cfg.sensors.layout)
        self.rays_cs = np.ascontiguousarray(np.vstack([cs, self.ray_angles]))
        self.rparams = reward_params(cfg.reward)
        self.times = np.ascontiguousarray(f.time, dtype=np.float64)
        if len(self.flows) == 1:  # the record's cached packed copy, shared by every env on it
            self.uv, self.grid = flow_arrays(f, self.time_mode)
            self.uvs, self.grids = self.uv.reshape(1, -1), self.grid.reshape(1, -1)
        else:
            self.uvs, self.grids = stacked_flow_arrays(self.flows, self.time_mode)
            self.uv, self.grid = self.uvs[0], self.grids[0]

        bound = ([math.pi, cfg.airspeed_max] if kin
                 else [cfg.accel_max, cfg.angular_accel_max])
        self.action_space = spaces.Box(low=-np.array(bound, np.float32),
                                       high=np.array(bound, np.float32), dtype=np.float32)
        # Bounds that depend only on the config and the geometry, so that the training and
        # the held-out env have the same spaces (SB3 refuses to load a model on an env whose
        # spaces differ); what the flow can add (the last step's reach out of the domain, the
        # ground speed) is unbounded, as CartPole's velocities are.
        big = float(np.finfo(np.float32).max)
        low = np.array([-math.pi, -math.pi, 0.0] + [0.0] * N_RAYS, np.float32)
        high = np.array([math.pi, math.pi, big] + [cfg.sensors.range] * N_RAYS, np.float32)
        if cfg.sensors.motion:
            # |v| <= cap after every step (the start speed may exceed it), ground = v + v_flow,
            # and omega integrates |omega_dot| <= angular_accel_max for at most max_steps.
            air = max(self.speed_cap, cfg.initial_speed) * 1.01
            omega = cfg.angular_accel_max * cfg.max_steps * self.dt * 1.01
            m = np.array([air, air, big, big, omega], np.float32)
            low, high = np.concatenate([low, -m]), np.concatenate([high, m])
        self.observation_space = spaces.Box(low=low, high=high, dtype=np.float32)

        self._alloc_state(K.F_SIZE, self.observation_space.shape[0])

    def _start_frames(self, cfg: EnvConfig, f: FlowField) -> tuple[int, int]:
        return start_frame_range(cfg.max_steps, self.dt, cfg.start_frames, f.nt, f.dt,
                                 self.time_mode)

    def _reset_kernel(self, mask: np.ndarray, draw: bool) -> None:
        self._kernel_reset(mask, K.DRAW if draw else K.RESTATE)

    def _kernel_reset(self, mask: np.ndarray, mode: int) -> None:
        K.reset_envs(mask, mode, self.fs, self.ist, self.seeds, self.params, self.times,
                     self.uvs, self.grids, self.rects_l, self.circles_l, self.counts,
                     self.areas, self.rays_cs, self.obs)

    def _draw(self, mask: np.ndarray, idx: np.ndarray, overrides: Mapping[str, Any]) -> None:
        """Draw new episodes; the ``layout`` override (a layout index, or name) draws them in
        that layout (the same draws otherwise, start and target in its areas)."""
        if "layout" not in overrides:
            self._kernel_reset(mask, K.DRAW)
            return
        want = np.broadcast_to(np.asarray(overrides["layout"]), (idx.size,))
        if want.dtype.kind in "US":
            unknown = sorted(set(want.tolist()) - set(self.layout_names))
            if unknown:
                raise UavflowError(f"unknown layout(s) {unknown}; this env has "
                                   f"{list(self.layout_names)}")
            want = np.array([self.layout_names.index(w) for w in want.tolist()], np.int64)
        elif want.dtype.kind not in "iu":
            raise UavflowError(f"layout must be a layout index or name, got {want.dtype}")
        if np.any((want < 0) | (want >= len(self.layouts))):
            raise UavflowError(f"layout must be in [0, {len(self.layouts)})")
        self.ist[idx, K.I_LAYOUT] = want
        self._kernel_reset(mask, K.DRAW_IN_LAYOUT)

    def layout_flow(self, i: int) -> FlowField:
        """The record of env i's current layout."""
        return self.flows[int(self.ist[i, K.I_LAYOUT])]

    def start_facts(self) -> dict[str, np.ndarray]:
        return {**super().start_facts(), "layout": self.ist[:, K.I_LAYOUT].copy()}

    def episode_stats(self) -> dict[str, np.ndarray]:
        return {**super().episode_stats(), "layout": self.ist[:, K.I_LAYOUT].copy()}

    def privileged_state(self) -> np.ndarray:
        """(N, 5) float32: :data:`uavflow.envs.kernel.PRIVILEGED_STATE` of the current state."""
        out = np.empty((self.n, len(K.PRIVILEGED_STATE)), np.float32)
        K.privileged_state(self.fs, self.ist, self.params, self.uvs, self.grids, out)
        return out

    def _step_kernel(self, a: np.ndarray) -> None:
        step = K.step_envs_heading_speed if self.params[K.P_KIN] else K.step_envs
        step(a, self.fs, self.ist, self.seeds, self.params, self.rparams, self.times, self.uvs,
             self.grids, self.rects_l, self.circles_l, self.counts, self.areas, self.obs,
             self.rew, self.terminated, self.truncated, self.ended, self.reset_now, self.terms,
             self.rays_cs)


def _padded(arrays: list[np.ndarray], width: int) -> np.ndarray:
    """(L, max rows, width) float64: the arrays stacked, zero rows after each one's own."""
    out = np.zeros((len(arrays), max(a.shape[0] for a in arrays), width))
    for row, a in zip(out, arrays, strict=True):
        row[:a.shape[0]] = a
    return out
