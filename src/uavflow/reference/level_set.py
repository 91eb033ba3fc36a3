"""Lower bound on the arrival time: the reachable front of a speed-bounded vehicle in the flow.

A vehicle whose own speed is at most ``F`` in the time-varying flow ``u(x, t)`` can be,
at time t, anywhere inside the zero level set of the solution of (Lolla, Lermusiaux et
al., "Time-optimal path planning in dynamic flows using level set equations", 2014)

    d(phi)/dt + F |grad phi| + u . grad phi = 0,     phi(x, t0) = |x - x_start|,

with the buildings and the outside of the domain forbidden: after every step
``phi = max(phi, -psi)``, psi the signed distance to the forbidden set (positive in free
space). The first time the front touches the target disc is the minimum arrival time of
that vehicle, which has no acceleration or turn-rate limits and may fly at the speed cap
at once: for the urban env it is a *lower bound* on any pilot's arrival time. A target the
front cannot reach within the horizon is certainly infeasible.

Scheme: the record's grid (velocities at the nodes, linear in time between frames with
the sampler's clamp/wrap rules), second-order ENO one-sided differences, Godunov upwinding
of ``F |grad phi|`` and upwinding of the advection by the sign of each velocity component
(a monotone scheme at first order), TVD Runge-Kutta 2 in time at CFL ``cfl``, linear
extrapolation at the domain edges, and every ``reinit_every`` steps a few iterations of
Sussman's reinitialisation ``phi_tau + S(phi0) (|grad phi| - 1) = 0`` so that phi stays
close to a signed distance. The front starts as the disc of radius ``1.5 dx`` around the
start after the time ``1.5 dx / F`` it takes to grow there, carried by the flow at the
start (exact to O(dx^2)). The arrival is the first step where phi, interpolated
bilinearly, is <= 0 at one of 128 points on the target circle (or its centre for
``radius = 0``), located inside the step by linear interpolation of that minimum.

All episodes of a batch are solved in one ``numba`` ``prange`` loop (one episode per thread).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

from uavflow.envs.dynamics import _axis
from uavflow.errors import UavflowError
from uavflow.flow.dataset import FlowField

N_TARGET_POINTS = 128


def forbidden_distance(flow: FlowField) -> np.ndarray:
    """Signed distance ``(ny, nx)`` at the grid nodes to the forbidden set (the buildings
    and the outside of the domain): positive in free space."""
    X, Y = np.meshgrid(flow.x, flow.y)
    xmin, xmax, ymin, ymax = flow.bounds
    psi = np.minimum.reduce([X - xmin, xmax - X, Y - ymin, ymax - Y])
    for x0, x1, y0, y1 in flow.obstacles:
        qx = np.abs(X - 0.5 * (x0 + x1)) - 0.5 * (x1 - x0)
        qy = np.abs(Y - 0.5 * (y0 + y1)) - 0.5 * (y1 - y0)
        d = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0)) + np.minimum(
            np.maximum(qx, qy), 0.0)
        psi = np.minimum(psi, d)
    for xc, yc, r in flow.circles:
        psi = np.minimum(psi, np.hypot(X - xc, Y - yc) - r)
    return psi


@njit(cache=True, error_model="numpy", inline="always")
def _at(phi: np.ndarray, j: int, i: int) -> float:
    """phi at node (j, i), linearly extrapolated beyond the edges (one axis at a time)."""
    ny, nx = phi.shape
    if i < 0:
        return phi[j, 0] + i * (phi[j, 1] - phi[j, 0])
    if i >= nx:
        return phi[j, nx - 1] + (i - nx + 1) * (phi[j, nx - 1] - phi[j, nx - 2])
    if j < 0:
        return phi[0, i] + j * (phi[1, i] - phi[0, i])
    if j >= ny:
        return phi[ny - 1, i] + (j - ny + 1) * (phi[ny - 1, i] - phi[ny - 2, i])
    return phi[j, i]


@njit(cache=True, error_model="numpy", inline="always")
def _minmod(a: float, b: float) -> float:
    if a * b <= 0.0:
        return 0.0
    return a if abs(a) < abs(b) else b


@njit(cache=True, error_model="numpy", inline="always")
def _eno2(phi: np.ndarray, j: int, i: int, dj: int, di: int, h: float) -> tuple[float, float]:
    """Second-order ENO backward and forward differences along (dj, di) at node (j, i)."""
    pm2 = _at(phi, j - 2 * dj, i - 2 * di)
    pm1 = _at(phi, j - dj, i - di)
    p0 = phi[j, i]
    pp1 = _at(phi, j + dj, i + di)
    pp2 = _at(phi, j + 2 * dj, i + 2 * di)
    d2m = pm2 - 2.0 * pm1 + p0
    d20 = pm1 - 2.0 * p0 + pp1
    d2p = p0 - 2.0 * pp1 + pp2
    back = (p0 - pm1 + 0.5 * _minmod(d2m, d20)) / h
    fwd = (pp1 - p0 - 0.5 * _minmod(d20, d2p)) / h
    return back, fwd


@njit(cache=True, error_model="numpy")
def _rate(phi: np.ndarray, U: np.ndarray, V: np.ndarray, k0: int, k1: int, ft: float,
          speed: float, dx: float, dy: float, out: np.ndarray) -> None:
    """out = -(F |grad phi| + u . grad phi), upwinded, with the flow at time fraction ft."""
    ny, nx = phi.shape
    for j in range(ny):
        for i in range(nx):
            u = U[k0, j, i] + (U[k1, j, i] - U[k0, j, i]) * ft
            v = V[k0, j, i] + (V[k1, j, i] - V[k0, j, i]) * ft
            bx, fx = _eno2(phi, j, i, 0, 1, dx)
            by, fy = _eno2(phi, j, i, 1, 0, dy)
            g2 = (max(bx, 0.0) ** 2 + min(fx, 0.0) ** 2 + max(by, 0.0) ** 2
                  + min(fy, 0.0) ** 2)
            adv = (u * bx if u > 0.0 else u * fx) + (v * by if v > 0.0 else v * fy)
            out[j, i] = -(speed * math.sqrt(g2) + adv)


@njit(cache=True, error_model="numpy")
def _reinit(phi: np.ndarray, psi: np.ndarray, dx: float, dy: float, iterations: int,
            work: np.ndarray) -> None:
    """Reinitialisation toward |grad phi| = 1 (Sussman, Smereka & Osher) with Russo &
    Smereka's subcell fix: nodes next to the interface relax to their distance estimated
    from the initial phi, so the interface does not move."""
    ny, nx = phi.shape
    h = min(dx, dy)
    dtau = 0.5 * h
    phi0 = phi.copy()
    dist = np.full((ny, nx), np.nan)  # subcell distance at nodes next to the interface
    for j in range(ny):
        for i in range(nx):
            p0 = phi0[j, i]
            near = False
            big = 1e-12
            for dj, di in ((0, 1), (0, -1), (1, 0), (-1, 0)):
                jj, ii = j + dj, i + di
                if 0 <= jj < ny and 0 <= ii < nx:
                    q = phi0[jj, ii]
                    if p0 * q < 0.0:
                        near = True
                    big = max(big, abs(q - p0))
            if near:
                gx = 0.5 * (_at(phi0, j, i + 1) - _at(phi0, j, i - 1))
                gy = 0.5 * (_at(phi0, j + 1, i) - _at(phi0, j - 1, i))
                big = max(big, math.sqrt(gx * gx + gy * gy))
                dist[j, i] = h * p0 / big
    for _ in range(iterations):
        for j in range(ny):
            for i in range(nx):
                p0 = phi0[j, i]
                if p0 == 0.0:
                    work[j, i] = 0.0
                    continue
                sg = 1.0 if p0 > 0.0 else -1.0
                if not math.isnan(dist[j, i]):
                    work[j, i] = phi[j, i] - dtau / h * (sg * abs(phi[j, i]) - dist[j, i])
                    continue
                bx, fx = _eno2(phi, j, i, 0, 1, dx)
                by, fy = _eno2(phi, j, i, 1, 0, dy)
                if sg > 0.0:
                    g2 = (max(max(bx, 0.0) ** 2, min(fx, 0.0) ** 2)
                          + max(max(by, 0.0) ** 2, min(fy, 0.0) ** 2))
                else:
                    g2 = (max(min(bx, 0.0) ** 2, max(fx, 0.0) ** 2)
                          + max(min(by, 0.0) ** 2, max(fy, 0.0) ** 2))
                work[j, i] = phi[j, i] - dtau * sg * (math.sqrt(g2) - 1.0)
        for j in range(ny):
            for i in range(nx):
                phi[j, i] = max(work[j, i], -psi[j, i])


@njit(cache=True, error_model="numpy", inline="always")
def _bilinear(phi: np.ndarray, x0: float, y0: float, dx: float, dy: float, x: float,
              y: float) -> float:
    ny, nx = phi.shape
    s = min(max((x - x0) / dx, 0.0), nx - 1.0)
    r = min(max((y - y0) / dy, 0.0), ny - 1.0)
    i = min(int(s), nx - 2)
    j = min(int(r), ny - 2)
    fx, fy = s - i, r - j
    lo = phi[j, i] + (phi[j, i + 1] - phi[j, i]) * fx
    hi = phi[j + 1, i] + (phi[j + 1, i + 1] - phi[j + 1, i]) * fx
    return lo + (hi - lo) * fy


@njit(cache=True, error_model="numpy", inline="always")
def _time_axis(t: float, tg: np.ndarray) -> tuple[int, int, float]:
    """Frames and fraction at time t: tg = (t0, dt, nt, wrap), the sampler's rules."""
    nt = int(tg[2])
    if nt == 1:
        return 0, 0, 0.0
    return _axis((t - tg[0]) / tg[1], nt, tg[3] != 0.0)


@njit(cache=True, error_model="numpy")
def _target_min(phi: np.ndarray, gx: np.ndarray, px: np.ndarray, py: np.ndarray) -> float:
    m = np.inf
    for q in range(px.size):
        m = min(m, _bilinear(phi, gx[0], gx[1], gx[2], gx[3], px[q], py[q]))
    return m


@njit(cache=True, error_model="numpy", inline="always")
def _speed_at(t: float, speed: float, v0: float, accel: float) -> float:
    """The front's speed t after the start: the cap, or less while accelerating from v0."""
    if accel <= 0.0:
        return speed
    return min(speed, v0 + accel * t)


@njit(cache=True, error_model="numpy")
def _time_to_radius(r: float, speed: float, v0: float, accel: float) -> float:
    """When the distance flown at :func:`_speed_at` reaches r."""
    if accel <= 0.0 or v0 >= speed:
        return r / speed
    tc = (speed - v0) / accel
    rc = v0 * tc + 0.5 * accel * tc * tc
    if r <= rc:
        return (-v0 + math.sqrt(v0 * v0 + 2.0 * accel * r)) / accel
    return tc + (r - rc) / speed


@njit(cache=True, error_model="numpy")
def _solve_one(sx: float, sy: float, t0: float, px: np.ndarray, py: np.ndarray,
               speed: float, t_max: float, dt: float, U: np.ndarray, V: np.ndarray,
               tg: np.ndarray, gx: np.ndarray, psi: np.ndarray, reinit_every: int,
               reinit_iterations: int, r0_cells: float, v0: float, accel: float,
               arrival: np.ndarray) -> float:
    """First arrival time (from t0) of the front from (sx, sy) at the target points, or
    inf when it does not arrive by t_max. Fills ``arrival`` with each node's arrival time
    (inf where the front never came)."""
    ny, nx = psi.shape
    x0, y0, dx, dy = gx[0], gx[1], gx[2], gx[3]
    r0 = r0_cells * max(dx, dy)
    tau = _time_to_radius(r0, speed, v0, accel)
    k0, k1, ft = _time_axis(t0, tg)
    # The flow at the start carries the initial disc (nearest node: O(dx) shift of an
    # O(dx) time, so O(dx^2)).
    i_s = min(max(int(round((sx - x0) / dx)), 0), nx - 1)
    j_s = min(max(int(round((sy - y0) / dy)), 0), ny - 1)
    us = U[k0, j_s, i_s] + (U[k1, j_s, i_s] - U[k0, j_s, i_s]) * ft
    vs = V[k0, j_s, i_s] + (V[k1, j_s, i_s] - V[k0, j_s, i_s]) * ft
    cx, cy = sx + us * tau, sy + vs * tau
    phi = np.empty((ny, nx))
    for j in range(ny):
        for i in range(nx):
            d = math.hypot(x0 + i * dx - cx, y0 + j * dy - cy) - r0
            phi[j, i] = max(d, -psi[j, i])
            arrival[j, i] = 0.0 if phi[j, i] <= 0.0 else np.inf
    m_old = _target_min(phi, gx, px, py)
    if m_old <= 0.0:  # the target is within 1.5 dx of the start: 0 is a (safe) bound
        return 0.0
    k1r = np.empty_like(phi)
    p1 = np.empty_like(phi)
    work = np.empty_like(phi)
    t = tau
    n = 0
    while t < t_max:
        h = min(dt, t_max - t)
        a0, a1, fa = _time_axis(t0 + t, tg)
        _rate(phi, U, V, a0, a1, fa, _speed_at(t, speed, v0, accel), dx, dy, k1r)
        for j in range(ny):
            for i in range(nx):
                p1[j, i] = phi[j, i] + h * k1r[j, i]
        b0, b1, fb = _time_axis(t0 + t + h, tg)
        _rate(p1, U, V, b0, b1, fb, _speed_at(t + h, speed, v0, accel), dx, dy, k1r)
        for j in range(ny):
            for i in range(nx):
                new = max(0.5 * (phi[j, i] + p1[j, i] + h * k1r[j, i]), -psi[j, i])
                if new <= 0.0 < phi[j, i]:
                    arrival[j, i] = t + h * phi[j, i] / (phi[j, i] - new)
                phi[j, i] = new
        n += 1
        if reinit_every > 0 and n % reinit_every == 0:
            _reinit(phi, psi, dx, dy, reinit_iterations, work)
        m_new = _target_min(phi, gx, px, py)
        if m_new <= 0.0:
            return t + h * m_old / (m_old - m_new)
        m_old = m_new
        t += h
    return np.inf


@njit(cache=True, error_model="numpy", parallel=True)
def _solve_many(starts: np.ndarray, t0s: np.ndarray, px: np.ndarray, py: np.ndarray,
                speed: float, t_max: float, dt: float, U: np.ndarray, V: np.ndarray,
                tg: np.ndarray, gx: np.ndarray, psi: np.ndarray, reinit_every: int,
                reinit_iterations: int, r0_cells: float, v0: float, accel: float, keep: bool,
                arrival: np.ndarray) -> np.ndarray:
    n = starts.shape[0]
    out = np.empty(n)
    ny, nx = psi.shape
    for e in prange(n):
        field = np.empty((ny, nx))
        out[e] = _solve_one(starts[e, 0], starts[e, 1], t0s[e], px[e], py[e], speed, t_max,
                            dt, U, V, tg, gx, psi, reinit_every, reinit_iterations, r0_cells, v0,
                            accel, field)
        if keep:
            arrival[e] = field
    return out


def coarsened(flow: FlowField, stride: int) -> FlowField:
    """The record on every ``stride``-th node (both axes must keep their end nodes)."""
    if (flow.x.size - 1) % stride or (flow.y.size - 1) % stride:
        raise UavflowError(f"stride {stride} does not divide the grid's {flow.x.size - 1} x "
                           f"{flow.y.size - 1} cells")
    sl = (slice(None), slice(None, None, stride), slice(None, None, stride))
    return FlowField(flow.x[::stride], flow.y[::stride], flow.time, flow.u[sl], flow.v[sl],
                     flow.solid[::stride, ::stride], flow.obstacles, flow.circles,
                     flow.periodic_x, flow.periodic_y, dict(flow.attrs), flow.path)


def reach_times(flow: FlowField, starts: np.ndarray, targets: np.ndarray, speed: float,
                t_max: float, *, t0: np.ndarray | float = 0.0, radius: float = 0.0,
                time_mode: str = "clamp", cfl: float = 0.5, reinit_every: int = 4,
                reinit_iterations: int = 2, r0_cells: float = 3.0, stride: int = 1,
                accel: float | None = None, initial_speed: float = 0.0,
                threads: int | None = None,
                return_fields: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Minimum arrival times (from each ``t0``) at the target discs of ``radius`` for a
    vehicle of speed at most ``speed`` relative to the flow, or inf where the front does not
    arrive within ``t_max``. ``starts``, ``targets``: (P, 2); ``t0``: flow time of each start.

    With ``accel`` the vehicle's own speed is also bounded by ``initial_speed + accel t``
    (it starts at ``initial_speed`` and accelerates at most at ``accel``): a tighter bound
    for a vehicle that starts slow. ``stride`` > 1 solves on every stride-th node of the
    record's grid (faster, coarser).
    With ``return_fields`` also the (P, ny, nx) arrival-time fields on that grid (for
    figures: the time-optimal path descends this field backward from the target)."""
    A = np.ascontiguousarray(np.atleast_2d(np.asarray(starts, np.float64)))
    B = np.atleast_2d(np.asarray(targets, np.float64))
    if A.shape != B.shape or A.shape[1] != 2:
        raise UavflowError(f"starts and targets must both be (P, 2), got {A.shape}, {B.shape}")
    if not speed > 0:
        raise UavflowError(f"speed must be positive, got {speed}")
    if flow.periodic_x or flow.periodic_y:
        raise UavflowError("the level-set bound needs a record that is not periodic in space")
    if stride > 1:
        flow = coarsened(flow, stride)
    n = A.shape[0]
    t0s = np.broadcast_to(np.asarray(t0, np.float64), (n,)).copy()
    if radius > 0:
        ang = 2 * np.pi * np.arange(N_TARGET_POINTS) / N_TARGET_POINTS
        px = B[:, :1] + radius * np.cos(ang)[None]
        py = B[:, 1:] + radius * np.sin(ang)[None]
    else:
        px, py = B[:, :1].copy(), B[:, 1:].copy()
    U = np.ascontiguousarray(flow.u)
    V = np.ascontiguousarray(flow.v)
    tg = np.array([flow.time[0], flow.dt if flow.nt > 1 else 1.0, flow.nt,
                   1.0 if time_mode == "wrap" else 0.0])
    gx = np.array([flow.x[0], flow.y[0], flow.dx, flow.dy])
    psi = forbidden_distance(flow)
    u_max = float(np.max(np.abs(U))) if U.size else 0.0
    v_max = float(np.max(np.abs(V))) if V.size else 0.0
    # Monotone when dt (F + |u|) / dx + dt (F + |v|) / dy <= 1.
    dt = cfl / ((speed + u_max) / flow.dx + (speed + v_max) / flow.dy)
    fields = np.empty((n if return_fields else 0, flow.y.size, flow.x.size))
    prev = numba.get_num_threads()
    if threads is not None:
        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    try:
        out = _solve_many(A, t0s, np.ascontiguousarray(px), np.ascontiguousarray(py),
                          float(speed), float(t_max), float(dt), U, V, tg, gx, psi,
                          int(reinit_every), int(reinit_iterations), float(r0_cells),
                          float(initial_speed), -1.0 if accel is None else float(accel),
                          return_fields, fields)
    finally:
        numba.set_num_threads(prev)
    return (out, fields) if return_fields else out


def _gradient(field: np.ndarray, h: float, axis: int) -> np.ndarray:
    """d(field)/d(axis) of arrival-time fields (P, ny, nx): central where both neighbours
    were reached, one-sided where one was, 0 where neither (inf marks unreached nodes)."""
    f = np.moveaxis(field, axis, -1)
    g = np.zeros_like(f)
    c, lo, hi = f[..., 1:-1], f[..., :-2], f[..., 2:]
    ok_lo, ok_hi, ok_c = np.isfinite(lo), np.isfinite(hi), np.isfinite(c)
    with np.errstate(invalid="ignore"):
        g[..., 1:-1] = np.where(ok_lo & ok_hi, (hi - lo) / (2 * h),
                                np.where(ok_hi & ok_c, (hi - c) / h,
                                         np.where(ok_lo & ok_c, (c - lo) / h, 0.0)))
        g[..., 0] = np.where(np.isfinite(f[..., 0]) & np.isfinite(f[..., 1]),
                             (f[..., 1] - f[..., 0]) / h, 0.0)
        g[..., -1] = np.where(np.isfinite(f[..., -1]) & np.isfinite(f[..., -2]),
                              (f[..., -1] - f[..., -2]) / h, 0.0)
    return np.moveaxis(g, -1, axis)


def _interp(fields: np.ndarray, x0: float, y0: float, dx: float, dy: float, x: np.ndarray,
            y: np.ndarray) -> np.ndarray:
    """Bilinear value of each field (P, ny, nx) at its own point (x[p], y[p])."""
    P, ny, nx = fields.shape
    s = np.clip((x - x0) / dx, 0.0, nx - 1.0)
    r = np.clip((y - y0) / dy, 0.0, ny - 1.0)
    i = np.minimum(s.astype(np.int64), nx - 2)
    j = np.minimum(r.astype(np.int64), ny - 2)
    fx, fy = s - i, r - j
    p = np.arange(P)
    lo = fields[p, j, i] + (fields[p, j, i + 1] - fields[p, j, i]) * fx
    hi = fields[p, j + 1, i] + (fields[p, j + 1, i + 1] - fields[p, j + 1, i]) * fx
    return lo + (hi - lo) * fy


def optimal_paths(flow: FlowField, starts: np.ndarray, targets: np.ndarray, speed: float,
                  t_max: float, *, step: float, t0: np.ndarray | float = 0.0,
                  radius: float = 0.0, time_mode: str = "clamp", stride: int = 1,
                  accel: float | None = None, initial_speed: float = 0.0,
                  threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The time-optimal paths of the level-set vehicle (see :func:`reach_times`), sampled
    every ``step`` from each start: arrival times (P,) and positions (P, M, 2), NaN after
    the arrival and for targets not reached.

    A path is traced backward from the first point of the target circle that the front
    reached: the vehicle flies along the normal of the front, so going back in time
    ``x' = -(u(x, t) + F(t) grad T / |grad T|)``, T the arrival-time field. The O(dx) drift of
    the traced path from the start is spread linearly in time along it, so that it begins
    exactly at the start."""
    from uavflow.flow.sampler import FlowSampler

    A = np.atleast_2d(np.asarray(starts, np.float64))
    B = np.atleast_2d(np.asarray(targets, np.float64))
    T, fields = reach_times(flow, A, B, speed, t_max, t0=t0, radius=radius,
                            time_mode=time_mode, stride=stride, accel=accel,
                            initial_speed=initial_speed, threads=threads, return_fields=True)
    grid = coarsened(flow, stride) if stride > 1 else flow
    x0, y0, dx, dy = grid.x[0], grid.y[0], grid.dx, grid.dy
    gx, gy = _gradient(fields, dx, 2), _gradient(fields, dy, 1)
    P = A.shape[0]
    t0s = np.broadcast_to(np.asarray(t0, np.float64), (P,))
    ok = np.isfinite(T)
    M = int(math.floor(np.max(T[ok]) / step)) + 2 if ok.any() else 1
    paths = np.full((P, M, 2), np.nan)
    if not ok.any():
        return T, paths
    # The entry point: the front stops when it first touches the target circle, so the
    # reached nodes nearest the target's centre (within a cell of the nearest) lie about
    # that point; their centroid's projection on the circle (the centre itself for a point
    # target).
    X, Y = np.meshgrid(grid.x, grid.y)
    d = np.where(np.isfinite(fields),
                 np.hypot(X[None] - B[:, 0, None, None], Y[None] - B[:, 1, None, None]), np.inf)
    band = d <= d.reshape(P, -1).min(1)[:, None, None] + max(dx, dy)
    cnt = np.maximum(band.sum((1, 2)), 1)
    ox = np.where(band, X[None], 0.0).sum((1, 2)) / cnt - B[:, 0]
    oy = np.where(band, Y[None], 0.0).sum((1, 2)) / cnt - B[:, 1]
    on = np.maximum(np.hypot(ox, oy), 1e-12)
    x, y = B[:, 0] + radius * ox / on, B[:, 1] + radius * oy / on
    sampler = FlowSampler(flow, time_mode)
    speed_of = (lambda t: np.full_like(t, speed)) if accel is None or accel <= 0 else (
        lambda t: np.minimum(speed, initial_speed + accel * np.maximum(t, 0.0)))
    Tf = np.where(ok, T, 0.0)
    # Backward from the arrival, in steps that land on the sampling times j * step.
    j = np.floor(Tf / step).astype(np.int64)
    last = np.minimum(j + 1, M - 1)
    paths[ok, last[ok]] = np.stack([x, y], 1)[ok]
    t = Tf.copy()
    while True:
        live = ok & (j >= 0)
        if not live.any():
            break
        h = np.where(live, t - np.maximum(j, 0) * step, 0.0)  # to the sample before t
        u, v = sampler.velocity(x, y, t0s + t)
        g1, g2 = _interp(gx, x0, y0, dx, dy, x, y), _interp(gy, x0, y0, dx, dy, x, y)
        norm = np.hypot(g1, g2)
        # Where the field has no gradient (next to the start), head back to the start.
        bx, by = A[:, 0] - x, A[:, 1] - y
        bn = np.maximum(np.hypot(bx, by), 1e-12)
        big = norm > 1e-9
        nx_ = np.where(big, g1 / np.maximum(norm, 1e-12), -bx / bn)
        ny_ = np.where(big, g2 / np.maximum(norm, 1e-12), -by / bn)
        F = speed_of(t)
        x, y, t = x - h * (u + F * nx_), y - h * (v + F * ny_), t - h
        w = np.flatnonzero(live)
        paths[w, j[w]] = np.stack([x[w], y[w]], 1)
        j = j - 1
    # Spread the drift from the start linearly along the path.
    drift = A - paths[:, 0]
    frac = 1.0 - np.arange(M)[None, :] * step / np.maximum(Tf, 1e-12)[:, None]
    paths += np.clip(frac, 0.0, 1.0)[..., None] * np.where(ok[:, None], drift, 0.0)[:, None]
    return T, paths
