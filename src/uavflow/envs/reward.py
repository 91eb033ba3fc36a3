"""The reward of the urban navigation environment: per-step terms and terminal rewards.

Per step (weights in :class:`~uavflow.envs.config.RewardConfig`), in the order of
:data:`TERMS` (the per-term breakdown the environments report):

- ``transition``: ``sigma * (d_prev - d)``, progress towards the target;
- ``obstacle``: ``-alpha * exp(-psi * d_min)``, d_min the shortest ray;
- ``free_space``: ``r_free`` when the ray straight ahead sees nothing within
  ``free_distance``;
- ``best_direction``: otherwise ``zeta * f(beta_best)`` with ``f = cos`` and
  ``beta_best`` the relative angle of the longest ray (ties go to the ray nearest
  straight ahead, then to the one on the right, k < 0). The paper writes
  ``zeta * beta_best``, which would reward turning left over right for no
  reason; ``cos`` is 1 when the most open direction is straight ahead and -1
  when it is behind, so the term rewards pointing where there is room;
- ``control``: ``c / (1 + |a| + |omega_dot|) - c_a |a| - c_w |omega_dot|`` (the
  authors' code; its two penalties are applied the right way round here);
- ``step``: a constant per step;
- ``energy``: ``-kappa * |v_prop|``. The paper defines ``v_prop`` as the UAV's
  velocity minus the flow velocity; read with the UAV velocity relative to the
  ground (``v + v_flow``), ``v_prop`` is the state velocity ``v`` itself, the
  air-relative velocity (``energy_velocity="airspeed"``, both presets). The
  authors' code subtracts the flow from the state velocity, ``|v - v_flow|``
  (``energy_velocity="authors"``). Evaluated at the end of the step;
- ``terminal``: success / crash / out-of-bounds / timeout reward on the step an
  episode ends (0 otherwise).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from uavflow.envs.config import RewardConfig
from uavflow.envs.sensors import AHEAD, N_RAYS

TERMS = ("transition", "obstacle", "free_space", "best_direction", "control", "step", "energy",
         "terminal")
N_TERMS = len(TERMS)

# Layout of the reward parameter vector.
(R_TRANS, R_OBS, R_DECAY, R_FREE, R_FREE_DIST, R_BEST, R_CTRL, R_ACC, R_ANG, R_STEP,
 R_ENERGY, R_ENERGY_AUTHORS, R_SUCCESS, R_CRASH, R_OOB, R_TIMEOUT) = range(16)
REWARD_SIZE = 16

#: Search order for the longest ray: straight ahead first, then outwards, right before left.
_BEST_ORDER = np.array([AHEAD + s * m for m in range(N_RAYS // 2 + 1) for s in (-1, 1)][1:],
                       dtype=np.int64)


def reward_params(cfg: RewardConfig) -> np.ndarray:
    """The reward configuration as the float64 vector the kernels read."""
    p = np.zeros(REWARD_SIZE)
    p[[R_TRANS, R_OBS, R_DECAY, R_FREE, R_FREE_DIST, R_BEST]] = (
        cfg.transition, cfg.obstacle, cfg.obstacle_decay, cfg.free_space, cfg.free_distance,
        cfg.best_direction)
    p[[R_CTRL, R_ACC, R_ANG, R_STEP, R_ENERGY]] = (
        cfg.control_bonus, cfg.accel_penalty, cfg.angular_accel_penalty, cfg.step, cfg.energy)
    p[R_ENERGY_AUTHORS] = 1.0 if cfg.energy_velocity == "authors" else 0.0
    p[[R_SUCCESS, R_CRASH, R_OOB, R_TIMEOUT]] = (cfg.success, cfg.crash, cfg.out_of_bounds,
                                                cfg.timeout)
    return p


@njit(cache=True, error_model="numpy", inline="always")
def step_terms(rp: np.ndarray, d_prev: float, d: float, rays: np.ndarray, ray_angles: np.ndarray,
               a: float, wd: float, v_prop: float, out: np.ndarray) -> None:
    """Fill ``out[:7]`` with the per-step terms (``out[7]``, terminal, is set by the caller)."""
    d_min = rays[0]
    for k in range(1, N_RAYS):
        d_min = min(d_min, rays[k])
    out[0] = rp[R_TRANS] * (d_prev - d)
    out[1] = -rp[R_OBS] * math.exp(-rp[R_DECAY] * d_min)
    if rays[AHEAD] >= rp[R_FREE_DIST]:
        out[2] = rp[R_FREE]
        out[3] = 0.0
    else:
        best = AHEAD
        for k in _BEST_ORDER:
            if rays[k] > rays[best]:
                best = k
        out[2] = 0.0
        out[3] = rp[R_BEST] * math.cos(ray_angles[best])
    aa, aw = abs(a), abs(wd)
    out[4] = rp[R_CTRL] / (1.0 + aa + aw) - rp[R_ACC] * aa - rp[R_ANG] * aw
    out[5] = rp[R_STEP]
    out[6] = -rp[R_ENERGY] * v_prop
