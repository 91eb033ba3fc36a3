"""The fused step of N 3D urban-navigation environments (the 3D twin of :mod:`.kernel`).

One ``@njit`` loop over the environments: NEXT_STEP autoreset, RK4 in the 3D flow
(:mod:`.dynamics3d`), the speed caps, the 3D range finders (:mod:`.sensors3d`), the reward
terms, the outcome and the episode statistics, with no numpy temporaries. Shared with the
2D kernel: the counter-based generator (:func:`~uavflow.envs.kernel.uniform`), the outcome
codes, the integer state layout, the segment's first-event rule
(:func:`~uavflow.envs.kernel.first_event`), the episode start, autoreset and end-of-step
bookkeeping (:func:`~uavflow.envs.kernel.start_clock`, :func:`~uavflow.envs.kernel.autoresets`,
:func:`~uavflow.envs.kernel.settle`), :func:`~uavflow.envs.dynamics.wrap_angle` and the
reward terms (:func:`~uavflow.envs.reward.step_terms`).

Reward, the 2D terms generalised:

- ``transition``: ``sigma (d_prev - d)`` with the 3D distance to the target;
- ``obstacle``: ``-alpha exp(-psi d_min)``, d_min the shortest of all 12 rays;
- ``free_space`` / ``best_direction``: on the horizontal fan exactly as in 2D (the ray
  straight ahead, the longest of the nine);
- ``control``: the 2D term with ``|a|`` read as ``|a| + |a_y|``, the 1-norm of the
  commanded linear acceleration: ``c / (1 + |a| + |a_y| + |omega_dot|)
  - c_a (|a| + |a_y|) - c_w |omega_dot|``;
- ``step``; ``energy`` ``-kappa |v_prop|`` with the 3D airspeed (``"authors"``:
  ``|v - v_flow|``; with the body model, whose state velocity is the ground velocity,
  always ``|v - v_flow|``); ``terminal`` as in 2D (a ground hit is a crash).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from uavflow.envs.dynamics import wrap_angle
from uavflow.envs.dynamics3d import advance3d, flow_velocity3d
from uavflow.envs.kernel import (
    CRASH,
    I_EPISODE,
    I_SIZE,
    OUT_OF_BOUNDS,
    RUNNING,
    SUCCESS,
    autoresets,
    first_event,
    settle,
    start_clock,
    uniform,
)
from uavflow.envs.reward import (
    R_DECAY,
    R_ENERGY_AUTHORS,
    R_OBS,
    step_terms,
)
from uavflow.envs.sensors import N_RAYS, RAY_ANGLES, ray_round
from uavflow.envs.sensors3d import N_RAYS3D, cast_ray3d, cast_rays3d, inside_box

__all__ = ["I_SIZE", "reset_envs3d", "step_envs3d"]

# Float state columns.
(F_X, F_Y, F_Z, F_PSI, F_VX, F_VY, F_VZ, F_OM, F_T, F_TX, F_TY, F_TZ, F_D, F_RET, F_ENERGY,
 F_PATH) = range(16)
F_SIZE = 16
# Environment parameter vector.
(P_DT, P_SUB, P_MAX_STEPS, P_AMAX, P_WMAX, P_AYMAX, P_CAP, P_VCAP, P_RADIUS, P_RANGE, P_GROUND,
 P_XMIN, P_XMAX, P_YMIN, P_YMAX, P_ZMIN, P_ZMAX, P_SX0, P_SX1, P_SY0, P_SY1, P_SZ0, P_SZ1,
 P_TX0, P_TX1, P_TY0, P_TY1, P_TZ0, P_TZ1, P_H0, P_H1, P_V0, P_F0, P_F1, P_MOTION,
 P_KAPPA) = range(36)
P_SIZE = 36
N_DRAWS = 8  # start x, y, z, target x, y, z, heading, start frame
N_BASE_OBS = 4 + N_RAYS3D  # heading, azimuth, elevation, distance, rays
N_MOTION_OBS = 7  # airspeed (3), ground velocity (3), yaw rate


@njit(cache=True, error_model="numpy", inline="always")
def _norm3(x: float, y: float, z: float) -> float:
    return math.sqrt(x * x + y * y + z * z)


@njit(cache=True, error_model="numpy")
def ray_sphere(ox: float, oy: float, oz: float, dx: float, dy: float, dz: float, xc: float,
               yc: float, zc: float, r: float) -> float:
    """Distance along the (unit-direction) ray to the closed ball, or inf (the 3D
    :func:`~uavflow.envs.sensors.ray_circle`)."""
    px, py, pz = ox - xc, oy - yc, oz - zc
    return ray_round(px * dx + py * dy + pz * dz, px * px + py * py + pz * pz - r * r)


@njit(cache=True, error_model="numpy", inline="always")
def _observe(fs: np.ndarray, i: int, p: np.ndarray, fu: float, fv: float, fw: float,
             boxes: np.ndarray, table: np.ndarray, rays: np.ndarray, obs: np.ndarray) -> None:
    x, y, z, psi = fs[i, F_X], fs[i, F_Y], fs[i, F_Z], fs[i, F_PSI]
    cast_rays3d(x, y, z, psi, boxes, p[P_GROUND] != 0.0, p[P_YMIN], p[P_RANGE], table, rays)
    ex, ey, ez = fs[i, F_TX] - x, fs[i, F_TY] - y, fs[i, F_TZ] - z
    obs[i, 0] = psi
    obs[i, 1] = wrap_angle(math.atan2(ez, ex) - psi)
    obs[i, 2] = math.atan2(ey, math.sqrt(ex * ex + ez * ez))
    obs[i, 3] = fs[i, F_D]
    for k in range(N_RAYS3D):
        obs[i, 4 + k] = rays[k]
    if p[P_MOTION] != 0.0:
        c, s = math.cos(psi), math.sin(psi)
        vx, vy, vz = fs[i, F_VX], fs[i, F_VY], fs[i, F_VZ]
        gx, gy, gz = vx + fu, vy + fv, vz + fw
        if p[P_KAPPA] != 0.0:  # the body model's state velocity is the ground velocity
            gx, gy, gz, vx, vy, vz = vx, vy, vz, vx - fu, vy - fv, vz - fw
        obs[i, N_BASE_OBS] = vx * c + vz * s
        obs[i, N_BASE_OBS + 1] = vz * c - vx * s
        obs[i, N_BASE_OBS + 2] = vy
        obs[i, N_BASE_OBS + 3] = gx * c + gz * s
        obs[i, N_BASE_OBS + 4] = gz * c - gx * s
        obs[i, N_BASE_OBS + 5] = gy
        obs[i, N_BASE_OBS + 6] = fs[i, F_OM]


@njit(cache=True, error_model="numpy")
def _reset_one(i: int, fs: np.ndarray, ist: np.ndarray, seeds: np.ndarray, p: np.ndarray,
               times: np.ndarray) -> None:
    s, e = seeds[i], ist[i, I_EPISODE]
    f0, f1 = int(p[P_F0]), int(p[P_F1])
    frame = f0 + min(int(uniform(s, e, 7) * (f1 - f0)), f1 - f0 - 1)
    psi = p[P_H0] + uniform(s, e, 6) * (p[P_H1] - p[P_H0])
    fs[i, F_X] = p[P_SX0] + uniform(s, e, 0) * (p[P_SX1] - p[P_SX0])
    fs[i, F_Y] = p[P_SY0] + uniform(s, e, 1) * (p[P_SY1] - p[P_SY0])
    fs[i, F_Z] = p[P_SZ0] + uniform(s, e, 2) * (p[P_SZ1] - p[P_SZ0])
    fs[i, F_TX] = p[P_TX0] + uniform(s, e, 3) * (p[P_TX1] - p[P_TX0])
    fs[i, F_TY] = p[P_TY0] + uniform(s, e, 4) * (p[P_TY1] - p[P_TY0])
    fs[i, F_TZ] = p[P_TZ0] + uniform(s, e, 5) * (p[P_TZ1] - p[P_TZ0])
    fs[i, F_PSI] = wrap_angle(psi)
    fs[i, F_VX] = p[P_V0] * math.cos(psi)
    fs[i, F_VY] = 0.0
    fs[i, F_VZ] = p[P_V0] * math.sin(psi)
    start_clock(i, frame, times[frame], F_OM, F_T, F_RET, fs, ist)


@njit(cache=True, error_model="numpy", inline="always")
def _begin(i: int, draw: bool, fs: np.ndarray, ist: np.ndarray, seeds: np.ndarray,
           p: np.ndarray, times: np.ndarray, uvw: np.ndarray, grid: np.ndarray,
           boxes: np.ndarray, table: np.ndarray, rays: np.ndarray, obs: np.ndarray) -> None:
    if draw:
        _reset_one(i, fs, ist, seeds, p, times)
    fs[i, F_D] = _norm3(fs[i, F_TX] - fs[i, F_X], fs[i, F_TY] - fs[i, F_Y],
                        fs[i, F_TZ] - fs[i, F_Z])
    fu, fv, fw = 0.0, 0.0, 0.0
    if p[P_MOTION] != 0.0:
        fu, fv, fw = flow_velocity3d(uvw, grid, fs[i, F_X], fs[i, F_Y], fs[i, F_Z], fs[i, F_T])
    _observe(fs, i, p, fu, fv, fw, boxes, table, rays, obs)


@njit(cache=True, error_model="numpy")
def reset_envs3d(mask: np.ndarray, draw: bool, fs: np.ndarray, ist: np.ndarray,
                 seeds: np.ndarray, p: np.ndarray, times: np.ndarray, uvw: np.ndarray,
                 grid: np.ndarray, boxes: np.ndarray, table: np.ndarray, obs: np.ndarray
                 ) -> None:
    """Start a new episode where ``mask`` (drawn when ``draw``, else from the state as it
    stands) and write its first observation."""
    rays = np.empty(N_RAYS3D)
    for i in range(fs.shape[0]):
        if mask[i]:
            _begin(i, draw, fs, ist, seeds, p, times, uvw, grid, boxes, table, rays, obs)


@njit(cache=True, error_model="numpy", inline="always")
def _exit(o: float, u: float, lo: float, hi: float, s: float) -> float:
    if u > 0.0:
        return min(s, (hi - o) / u)
    if u < 0.0:
        return min(s, (lo - o) / u)
    return s


@njit(cache=True, error_model="numpy")
def segment_outcome3d(x0: float, y0: float, z0: float, x: float, y: float, z: float,
                      seg: float, d: float, tx: float, ty: float, tz: float, radius: float,
                      boxes: np.ndarray, p: np.ndarray) -> int:
    """What the step's segment meets first: a box or the ground (CRASH), the domain's
    other faces (OUT_OF_BOUNDS, only if the step ends outside), the target ball (SUCCESS,
    also when passed through) or nothing; ties go to crash, then out of bounds."""
    xmin, xmax, ymin, ymax, zmin, zmax = (p[P_XMIN], p[P_XMAX], p[P_YMIN], p[P_YMAX],
                                          p[P_ZMIN], p[P_ZMAX])
    outside = x < xmin or x > xmax or y < ymin or y > ymax or z < zmin or z > zmax
    if seg == 0.0:
        if inside_box(x, y, z, boxes) or y <= ymin:
            return CRASH
        if outside:
            return OUT_OF_BOUNDS
        return SUCCESS if d <= radius else RUNNING
    ux, uy, uz = (x - x0) / seg, (y - y0) / seg, (z - z0) / seg
    s_hit = cast_ray3d(x0, y0, z0, ux, uy, uz, boxes, True, ymin, np.inf)
    s_out = np.inf
    if outside:
        s_out = max(_exit(z0, uz, zmin, zmax, _exit(y0, uy, ymin, ymax,
                                                    _exit(x0, ux, xmin, xmax, np.inf))), 0.0)
    s_tgt = 0.0 if d <= radius else ray_sphere(x0, y0, z0, ux, uy, uz, tx, ty, tz, radius)
    return first_event(seg, s_hit, s_out, s_tgt, outside)


@njit(cache=True, error_model="numpy", inline="always")
def _finish(i: int, s: tuple[float, ...], t: float, a_lin: float, wd: float, fs: np.ndarray,
            ist: np.ndarray, p: np.ndarray, rp: np.ndarray, uvw: np.ndarray, grid: np.ndarray,
            boxes: np.ndarray, table: np.ndarray, rays: np.ndarray, obs: np.ndarray,
            rew: np.ndarray, terminated: np.ndarray, truncated: np.ndarray, ended: np.ndarray,
            terms: np.ndarray) -> None:
    """After the dynamics of env i: observation, reward, outcome, episode statistics."""
    x0, y0, z0 = fs[i, F_X], fs[i, F_Y], fs[i, F_Z]
    x, y, z = s[0], s[1], s[2]
    fs[i, F_X], fs[i, F_Y], fs[i, F_Z], fs[i, F_PSI] = x, y, z, wrap_angle(s[3])
    fs[i, F_VX], fs[i, F_VY], fs[i, F_VZ], fs[i, F_OM], fs[i, F_T] = s[4], s[5], s[6], s[7], t
    d_prev = fs[i, F_D]
    d = _norm3(fs[i, F_TX] - x, fs[i, F_TY] - y, fs[i, F_TZ] - z)
    fs[i, F_D] = d
    fu, fv, fw = 0.0, 0.0, 0.0
    body = p[P_KAPPA] != 0.0
    if p[P_MOTION] != 0.0 or rp[R_ENERGY_AUTHORS] != 0.0 or body:
        fu, fv, fw = flow_velocity3d(uvw, grid, x, y, z, t)
    _observe(fs, i, p, fu, fv, fw, boxes, table, rays, obs)

    if rp[R_ENERGY_AUTHORS] != 0.0 or body:  # the body's airspeed is |v - v_flow|
        v_prop = _norm3(s[4] - fu, s[5] - fv, s[6] - fw)
    else:
        v_prop = _norm3(s[4], s[5], s[6])
    step_terms(rp, d_prev, d, rays[:N_RAYS], RAY_ANGLES, a_lin, wd, v_prop, terms[i])
    d_min = rays[0]
    for k in range(1, N_RAYS3D):
        d_min = min(d_min, rays[k])
    terms[i, 1] = -rp[R_OBS] * math.exp(-rp[R_DECAY] * d_min)

    seg = _norm3(x - x0, y - y0, z - z0)
    outcome = segment_outcome3d(x0, y0, z0, x, y, z, seg, d, fs[i, F_TX], fs[i, F_TY],
                                fs[i, F_TZ], p[P_RADIUS], boxes, p)
    settle(i, outcome, p[P_MAX_STEPS], v_prop * p[P_DT], seg, F_RET, fs, ist, rp, rew,
           terminated, truncated, ended, terms)


@njit(cache=True, error_model="numpy")
def step_envs3d(actions: np.ndarray, fs: np.ndarray, ist: np.ndarray, seeds: np.ndarray,
                p: np.ndarray, rp: np.ndarray, times: np.ndarray, uvw: np.ndarray,
                grid: np.ndarray, boxes: np.ndarray, table: np.ndarray, obs: np.ndarray,
                rew: np.ndarray, terminated: np.ndarray, truncated: np.ndarray,
                ended: np.ndarray, reset_now: np.ndarray, terms: np.ndarray) -> None:
    """Advance every environment one step (NEXT_STEP autoreset for those that had ended);
    ``actions`` (N, 3) = acceleration along the heading, yaw and vertical acceleration."""
    rays = np.empty(N_RAYS3D)
    dt, sub, cap, vcap = p[P_DT], int(p[P_SUB]), p[P_CAP], p[P_VCAP]
    amax, wmax, aymax = p[P_AMAX], p[P_WMAX], p[P_AYMAX]
    for i in range(fs.shape[0]):
        if autoresets(i, ist, rew, terminated, truncated, ended, reset_now, terms):
            _begin(i, True, fs, ist, seeds, p, times, uvw, grid, boxes, table, rays, obs)
            continue
        a = min(max(actions[i, 0], -amax), amax)
        wd = min(max(actions[i, 1], -wmax), wmax)
        ay = min(max(actions[i, 2], -aymax), aymax)
        st = (fs[i, F_X], fs[i, F_Y], fs[i, F_Z], fs[i, F_PSI], fs[i, F_VX], fs[i, F_VY],
              fs[i, F_VZ], fs[i, F_OM])
        s = advance3d(st, a, wd, ay, p[P_KAPPA], fs[i, F_T], dt, sub, cap, vcap, uvw, grid)
        _finish(i, s, fs[i, F_T] + dt, abs(a) + abs(ay), wd, fs, ist, p, rp, uvw, grid, boxes,
                table, rays, obs, rew, terminated, truncated, ended, terms)
