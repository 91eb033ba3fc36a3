"""UAV point-mass dynamics in a time-resolved 3D flow (the 3D twin of :mod:`.dynamics`).

Coordinates as the records': x streamwise, y vertical, z spanwise. State
``(x, y, z, psi, vx, vy, vz, omega)``: position, heading ``psi`` (the yaw angle in the
horizontal x-z plane, horizontal direction ``(cos psi, sin psi)`` in (x, z)), the UAV's own
(air-relative) velocity and the yaw rate. Controls ``a`` (acceleration along the heading),
``omega_dot`` (yaw acceleration) and ``a_y`` (vertical acceleration), constant over a step:

    d(x, y, z)/dt = v + v_flow(x, y, z, t),
    d(vx, vz)/dt = a (cos psi, sin psi),  dvy/dt = a_y,
    dpsi/dt = omega,                      domega/dt = omega_dot.

Classical RK4 (the tableau of :func:`uavflow.envs.dynamics.rk4_step`) samples the flow at
every stage, trilinear in space and linear in time (:func:`flow_velocity3d`, with the 2D
sampler's edge, periodic and time-mode rules: :func:`uavflow.envs.dynamics._axis`). After
each RK4 step the horizontal airspeed ``|(vx, vz)|`` is capped by the 2D
:func:`~uavflow.envs.dynamics.cap_speed` and the vertical one ``|vy|`` is clipped at its own
cap. Everything is ``@njit`` on scalars so the fused kernel can inline it.

The body model (``kappa > 0``, config ``body``): ``v`` is the ground velocity of a body of
mass m, drag coefficient C_d and frontal area A, pushed by the thrust per unit mass
``(a cos psi, a_y, a sin psi)`` and dragged by the air-relative velocity:

    d(x, y, z)/dt = v,
    dv/dt = (a cos psi, a_y, a sin psi) - kappa |v - v_flow| (v - v_flow),

``kappa = rho C_d A h / (2 m)`` (the drag ``F = -1/2 rho C_d A |v - u_f| (v - u_f)`` per unit
mass, in units of h); ``a_y`` is the thrust beyond the weight (hover compensated). The
terminal air-relative speed under a constant thrust ``T/m`` is ``sqrt(T / (m kappa))``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from uavflow.envs.dynamics import _axis, cap_speed, packed_velocity
from uavflow.flow.dataset import FlowField3D

(G_X0, G_Y0, G_Z0, G_T0, G_DX, G_DY, G_DZ, G_DT, G_NX, G_NY, G_NZ, G_NT, G_PZ,
 G_WRAP) = range(14)
GRID_SIZE = 14

def flow_arrays3d(flow: FlowField3D, time_mode: str) -> tuple[np.ndarray, np.ndarray]:
    """``(uvw, grid)`` for the kernels: float32 (u, v, w) flattened as
    ``(((kz * ny + j) * nx + i) * nt + k) * 3 + c`` (time fastest, as in 2D, for the cache),
    and the float64 grid description."""
    grid = np.zeros(GRID_SIZE)
    grid[[G_X0, G_Y0, G_Z0, G_T0]] = flow.x[0], flow.y[0], flow.z[0], flow.time[0]
    grid[[G_DX, G_DY, G_DZ, G_DT]] = (*((a[-1] - a[0]) / (a.size - 1)
                                        for a in (flow.x, flow.y, flow.z)), flow.dt)
    grid[[G_NX, G_NY, G_NZ, G_NT]] = flow.x.size, flow.y.size, flow.z.size, flow.nt
    grid[G_PZ] = float(flow.periodic_z)
    grid[G_WRAP] = 1.0 if time_mode == "wrap" else 0.0
    return packed_velocity(flow, ("u", "v", "w")), grid


@njit(cache=True, error_model="numpy", inline="always")
def _corner(uvw: np.ndarray, c: int, a0: int, a1: int, ft: float) -> tuple[float, float, float]:
    a, b = uvw[c + a0], uvw[c + a1]
    u = a + (b - a) * ft
    a, b = uvw[c + a0 + 1], uvw[c + a1 + 1]
    v = a + (b - a) * ft
    a, b = uvw[c + a0 + 2], uvw[c + a1 + 2]
    return u, v, a + (b - a) * ft


@njit(cache=True, error_model="numpy", inline="always")
def _lerp3(p: tuple[float, float, float], q: tuple[float, float, float], f: float
           ) -> tuple[float, float, float]:
    return p[0] + (q[0] - p[0]) * f, p[1] + (q[1] - p[1]) * f, p[2] + (q[2] - p[2]) * f


@njit(cache=True, error_model="numpy", inline="always")
def flow_velocity3d(uvw: np.ndarray, grid: np.ndarray, x: float, y: float, z: float, t: float
                    ) -> tuple[float, float, float]:
    """Flow velocity (u, v, w) at (x, y, z, t): trilinear in space, linear in time."""
    nx, ny, nz, nt = int(grid[G_NX]), int(grid[G_NY]), int(grid[G_NZ]), int(grid[G_NT])
    i0, i1, fx = _axis((x - grid[G_X0]) / grid[G_DX], nx, False)
    j0, j1, fy = _axis((y - grid[G_Y0]) / grid[G_DY], ny, False)
    k0, k1, fz = _axis((z - grid[G_Z0]) / grid[G_DZ], nz, grid[G_PZ] != 0.0)
    if nt == 1:
        t0, t1, ft = 0, 0, 0.0
    else:
        t0, t1, ft = _axis((t - grid[G_T0]) / grid[G_DT], nt, grid[G_WRAP] != 0.0)
    a0, a1 = 3 * t0, 3 * t1
    r00, r10 = (k0 * ny + j0) * nx, (k0 * ny + j1) * nx
    r01, r11 = (k1 * ny + j0) * nx, (k1 * ny + j1) * nx
    c000 = _corner(uvw, 3 * (r00 + i0) * nt, a0, a1, ft)
    c100 = _corner(uvw, 3 * (r00 + i1) * nt, a0, a1, ft)
    c010 = _corner(uvw, 3 * (r10 + i0) * nt, a0, a1, ft)
    c110 = _corner(uvw, 3 * (r10 + i1) * nt, a0, a1, ft)
    c001 = _corner(uvw, 3 * (r01 + i0) * nt, a0, a1, ft)
    c101 = _corner(uvw, 3 * (r01 + i1) * nt, a0, a1, ft)
    c011 = _corner(uvw, 3 * (r11 + i0) * nt, a0, a1, ft)
    c111 = _corner(uvw, 3 * (r11 + i1) * nt, a0, a1, ft)
    lo = _lerp3(_lerp3(c000, c100, fx), _lerp3(c010, c110, fx), fy)
    hi = _lerp3(_lerp3(c001, c101, fx), _lerp3(c011, c111, fx), fy)
    return _lerp3(lo, hi, fz)


State3D = tuple[float, float, float, float, float, float, float, float]


@njit(cache=True, error_model="numpy", inline="always")
def _rhs(s: State3D, a: float, wd: float, ay: float, kappa: float, t: float, uvw: np.ndarray,
         grid: np.ndarray) -> State3D:
    u, v, w = flow_velocity3d(uvw, grid, s[0], s[1], s[2], t)
    ax, az = a * math.cos(s[3]), a * math.sin(s[3])
    if kappa == 0.0:
        return s[4] + u, s[5] + v, s[6] + w, s[7], ax, ay, az, wd
    # Body model: v is the ground velocity, dragged by the air-relative velocity.
    rx, ry, rz = s[4] - u, s[5] - v, s[6] - w
    k = kappa * math.sqrt(rx * rx + ry * ry + rz * rz)
    return s[4], s[5], s[6], s[7], ax - k * rx, ay - k * ry, az - k * rz, wd


@njit(cache=True, error_model="numpy", inline="always")
def _axpy(s: State3D, h: float, k: State3D) -> State3D:
    return (s[0] + h * k[0], s[1] + h * k[1], s[2] + h * k[2], s[3] + h * k[3],
            s[4] + h * k[4], s[5] + h * k[5], s[6] + h * k[6], s[7] + h * k[7])


@njit(cache=True, error_model="numpy")
def rk4_step3d(s: State3D, a: float, wd: float, ay: float, kappa: float, t: float, h: float,
               uvw: np.ndarray, grid: np.ndarray) -> State3D:
    """One classical RK4 step of length ``h`` from time ``t`` of the state
    ``(x, y, z, psi, vx, vy, vz, omega)`` (controls held constant; ``kappa`` > 0: the body
    model)."""
    k1 = _rhs(s, a, wd, ay, kappa, t, uvw, grid)
    hh = 0.5 * h
    k2 = _rhs(_axpy(s, hh, k1), a, wd, ay, kappa, t + hh, uvw, grid)
    k3 = _rhs(_axpy(s, hh, k2), a, wd, ay, kappa, t + hh, uvw, grid)
    k4 = _rhs(_axpy(s, h, k3), a, wd, ay, kappa, t + h, uvw, grid)
    g = h / 6.0
    return (s[0] + g * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            s[1] + g * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            s[2] + g * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
            s[3] + g * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
            s[4] + g * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
            s[5] + g * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]),
            s[6] + g * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6]),
            s[7] + g * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7]))


@njit(cache=True, error_model="numpy")
def advance3d(s: State3D, a: float, wd: float, ay: float, kappa: float, t: float, dt: float,
              substeps: int, cap: float, vcap: float, uvw: np.ndarray, grid: np.ndarray
              ) -> State3D:
    """One agent step: ``substeps`` RK4 steps of ``dt / substeps``; after each the
    horizontal speed is capped at ``cap`` and the vertical one at ``vcap`` (inf for the
    body model, whose drag bounds its speed)."""
    h = dt / substeps
    for n in range(substeps):
        s = rk4_step3d(s, a, wd, ay, kappa, t + n * h, h, uvw, grid)
        vx, vz = cap_speed(s[4], s[6], cap)
        vy = min(max(s[5], -vcap), vcap)
        s = (s[0], s[1], s[2], s[3], vx, vy, vz, s[7])
    return s


@njit(cache=True, error_model="numpy")
def sample_many3d(uvw: np.ndarray, grid: np.ndarray, x: np.ndarray, y: np.ndarray,
                  z: np.ndarray, t: np.ndarray) -> np.ndarray:
    """:func:`flow_velocity3d` at many points, ``(n, 3)`` (for tests and tools)."""
    out = np.empty((x.size, 3))
    for n in range(x.size):
        out[n, 0], out[n, 1], out[n, 2] = flow_velocity3d(uvw, grid, x[n], y[n], z[n], t[n])
    return out
