"""State, parameters and bookkeeping of N 3D urban-navigation environments.

:class:`EnvCore3D` is the 3D :class:`~uavflow.envs.core.EnvCore`: the same interface (the
single and the vector env classes of 2D drive it unchanged), its kernels those of
:mod:`uavflow.envs.kernel3d`.
"""

from __future__ import annotations

import math
import os

import numpy as np
from gymnasium import spaces

from uavflow.envs import kernel3d as K3
from uavflow.envs.config import resolve_time_mode
from uavflow.envs.config3d import EnvConfig3D, Volume
from uavflow.envs.core import CoreBase, start_frame_range
from uavflow.envs.dynamics3d import flow_arrays3d
from uavflow.envs.reward import reward_params
from uavflow.envs.sensors3d import N_RAYS3D, ray_table
from uavflow.errors import ConfigError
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


class EnvCore3D(CoreBase):
    """N 3D urban-navigation environments: packed parameters, state arrays, kernel calls."""

    col_t, col_ret = K3.F_T, K3.F_RET
    col_pos, col_target = [K3.F_X, K3.F_Y, K3.F_Z], [K3.F_TX, K3.F_TY, K3.F_TZ]
    col_heading, col_heading_velocity = K3.F_PSI, (K3.F_VX, K3.F_VZ)  # yaw in the x-z plane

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
        self._resolve_scales(cfg, f)
        self.vertical_speed_cap = (cfg.vertical_speed_cap if cfg.vertical_speed_cap is not None
                                   else cfg.vertical_speed_cap_factor * self.flow_speed)
        if cfg.body is None and not (self.speed_cap > 0 and self.vertical_speed_cap > 0):
            raise ConfigError("the flow is still (v_ref = 0), so set the env's speed_cap and "
                              "vertical_speed_cap")
        self.time_mode = resolve_time_mode(cfg.time_mode, f.periodic_time)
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

        self._alloc_state(K3.F_SIZE, self.observation_space.shape[0])

    def _kernel_args(self) -> tuple:
        return (self.params, self.times, self.uvw, self.grid, self.boxes, self.table, self.obs)

    def _reset_kernel(self, mask: np.ndarray, draw: bool) -> None:
        K3.reset_envs3d(mask, draw, self.fs, self.ist, self.seeds, *self._kernel_args())

    def _step_kernel(self, a: np.ndarray) -> None:
        K3.step_envs3d(a, self.fs, self.ist, self.seeds, self.params, self.rparams, self.times,
                       self.uvw, self.grid, self.boxes, self.table, self.obs, self.rew,
                       self.terminated, self.truncated, self.ended, self.reset_now, self.terms)
