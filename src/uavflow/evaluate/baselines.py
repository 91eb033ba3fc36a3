"""Non-learning baselines, evaluated by the same code as the agents.

Both read the true state of the UAV (they are privileged: no sensors, no observation
normaliser) and neither plans with the flow.

- :class:`StraightPolicy`: turn toward the target and fly at cruise speed; ignores
  buildings and flow (it tracks its own, air-relative velocity). It also flies the 3D env
  (:class:`TrackingController3D`).
- :class:`PlannerPolicy`: the shortest path on the occupancy grid (Dijkstra with
  ``scipy.sparse.csgraph`` on an 8-connected grid, buildings, ground and domain edges
  inflated by a margin, then shortened by line-of-sight string pulling), followed by pure
  pursuit of a point ``lookahead`` ahead on the path. The path ignores the flow; the tracking
  loop feels it, as a real UAV would through its ground velocity (GPS).

Both share :class:`TrackingController`, which turns a desired velocity into the env's
controls ``(a, omega_dot)``. Thrust acts only along the heading and the angular
acceleration is small (|omega_dot| <= pi/4, a quarter turn takes ~2.8 time units), so the
controller thrusts along the heading by the projection of the velocity error and slews the
heading toward that error with a braking-distance limit on the turn rate. Thrust may be
negative, so it points the heading along the error or against it, whichever is nearer.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from uavflow.envs.core3d import EnvCore3D
from uavflow.errors import UavflowError
from uavflow.evaluate.pilots import FlightState, PilotOutput
from uavflow.flow.dataset import FlowField, shapes_mask
from uavflow.flow.sampler import FlowSampler

BASELINES = ("straight", "planner")
#: Default cruise speed of the baselines, as a fraction of the env's speed cap.
CRUISE_FRACTION = 0.5


def _line_error(direction: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Signed turn in [-pi/2, pi/2] that lines the heading up with ``direction`` or its
    opposite (thrust may be negative, so either serves)."""
    return (direction - heading + np.pi / 2) % np.pi - np.pi / 2


class TrackingController:
    """Controls ``(a, omega_dot)`` that make the UAV's velocity follow a desired velocity."""

    def __init__(self, accel_max: float, angular_accel_max: float, dt: float,
                 velocity_gain: float = 3.0, turn_fraction: float = 0.9,
                 gate_power: float = 16.0, small_error: float = 0.01) -> None:
        self.accel_max = accel_max
        self.angular_accel_max = angular_accel_max
        self.dt = dt
        self.velocity_gain = velocity_gain
        self.turn_fraction = turn_fraction
        self.gate_power = gate_power
        self.small_error = small_error

    def __call__(self, state: FlightState, desired_velocity: np.ndarray) -> np.ndarray:
        dv = desired_velocity - state.velocity
        err = np.hypot(dv[:, 0], dv[:, 1])
        speed = np.hypot(desired_velocity[:, 0], desired_velocity[:, 1])
        # At (almost) the desired velocity the error's direction is noise: hold the heading
        # along the desired velocity instead.
        small = err < self.small_error * np.maximum(speed, 1e-9)
        aim = np.where(small[:, None], desired_velocity, dv)
        e = _line_error(np.arctan2(aim[:, 1], aim[:, 0]), state.heading)
        # Turn-rate reference that can still be braked to rest at the wanted heading.
        alpha = self.angular_accel_max
        w_ref = np.sign(e) * np.minimum(np.sqrt(2 * self.turn_fraction * alpha * np.abs(e)),
                                        np.abs(e) / (2 * self.dt))
        omega_dot = np.clip((w_ref - state.omega) / self.dt, -alpha, alpha)
        # Thrust the projection of the error, only once the heading lines up with it: thrust
        # off the error's line adds velocity that only a later (slow) turn could remove.
        h = np.stack([np.cos(state.heading), np.sin(state.heading)], axis=1)
        gate = np.cos(_line_error(np.arctan2(dv[:, 1], dv[:, 0]), state.heading))
        a = self.velocity_gain * np.einsum("ij,ij->i", dv, h) * gate**self.gate_power
        a = np.clip(a, -self.accel_max, self.accel_max)
        return np.stack([a, omega_dot], axis=1).astype(np.float32)


class TrackingController3D:
    """Controls ``(a, omega_dot, a_y)`` for the 3D env: :class:`TrackingController` on the
    horizontal plane (x, z), where the yaw plays the 2D heading, and a proportional loop on
    the vertical velocity (the UAV thrusts vertically without turning)."""

    def __init__(self, horizontal: TrackingController, vertical_accel_max: float) -> None:
        self.horizontal = horizontal
        self.vertical_accel_max = vertical_accel_max

    def __call__(self, state: FlightState, desired_velocity: np.ndarray) -> np.ndarray:
        flat = replace(state, position=state.position[:, 0::2],
                       velocity=state.velocity[:, 0::2], target=state.target[:, 0::2])
        a_w = self.horizontal(flat, desired_velocity[:, 0::2])
        dvy = desired_velocity[:, 1] - state.velocity[:, 1]
        a_y = np.clip(self.horizontal.velocity_gain * dvy, -self.vertical_accel_max,
                      self.vertical_accel_max)
        return np.concatenate([a_w, a_y[:, None].astype(np.float32)], axis=1)


def _towards(position: np.ndarray, aim: np.ndarray, speed: float) -> np.ndarray:
    d = aim - position
    norm = np.hypot(d[:, 0], d[:, 1]) if d.shape[1] == 2 else np.linalg.norm(d, axis=1)
    dist = np.maximum(norm, 1e-9)
    return speed * d / dist[:, None]


class StraightPolicy:
    """Turn toward the target and fly at constant speed: buildings and flow ignored."""

    name = "straight"

    def __init__(self, controller: TrackingController | TrackingController3D,
                 speed: float) -> None:
        self.controller = controller
        self.speed = speed

    def reset(self, num_envs: int) -> None:
        del num_envs

    def act(self, obs: np.ndarray, state: FlightState, episode_start: np.ndarray) -> PilotOutput:
        del obs, episode_start
        return PilotOutput(self.controller(state, _towards(state.position, state.target,
                                                           self.speed)))

    def observe(self, reward: np.ndarray, terminated: np.ndarray, truncated: np.ndarray) -> None:
        del reward, terminated, truncated


class OccupancyGrid:
    """Free space of a flow's domain on a regular grid, obstacles inflated by ``margin``."""

    def __init__(self, flow: FlowField, resolution: float = 0.05, margin: float = 0.2) -> None:
        xmin, xmax, ymin, ymax = flow.bounds
        nx = int(round((xmax - xmin) / resolution)) + 1
        ny = int(round((ymax - ymin) / resolution)) + 1
        self.x = np.linspace(xmin, xmax, nx)
        self.y = np.linspace(ymin, ymax, ny)
        self.res = (self.x[1] - self.x[0], self.y[1] - self.y[0])
        X, Y = np.meshgrid(self.x, self.y)
        edge = ((X < xmin + margin) | (X > xmax - margin) | (Y < ymin + margin)
                | (Y > ymax - margin))
        self.blocked = shapes_mask(self.x, self.y, flow.obstacles, flow.circles, pad=margin) | edge
        self.shape = self.blocked.shape
        self.graph = self._graph()

    def _graph(self) -> coo_matrix:
        ny, nx = self.shape
        idx = np.arange(ny * nx).reshape(ny, nx)
        free = ~self.blocked
        rows, cols, wts = [], [], []
        dx, dy = self.res
        for sj, si in ((0, 1), (1, 0), (1, 1), (1, -1)):
            a = idx[max(0, -sj):ny - max(0, sj), max(0, -si):nx - max(0, si)]
            b = idx[max(0, sj):ny - max(0, -sj) or None, max(0, si):nx - max(0, -si) or None]
            fa = free.ravel()[a.ravel()] & free.ravel()[b.ravel()]
            if sj and si:  # no diagonal moves that clip a blocked corner
                ja, ia = np.divmod(a.ravel(), nx)
                fa &= free[ja + sj, ia] & free[ja, ia + si]
            rows.append(a.ravel()[fa])
            cols.append(b.ravel()[fa])
            wts.append(np.full(int(fa.sum()), math.hypot(si * dx, sj * dy)))
        r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
        n = ny * nx
        return coo_matrix((w, (r, c)), shape=(n, n)).tocsr()

    def node(self, p: np.ndarray) -> int:
        """The free cell nearest to point ``p`` (a start inside the margin still plans)."""
        ny, nx = self.shape
        i = int(np.clip(round((p[0] - self.x[0]) / self.res[0]), 0, nx - 1))
        j = int(np.clip(round((p[1] - self.y[0]) / self.res[1]), 0, ny - 1))
        if not self.blocked[j, i]:
            return j * nx + i
        fj, fi = np.nonzero(~self.blocked)
        k = int(np.argmin((self.x[fi] - p[0]) ** 2 + (self.y[fj] - p[1]) ** 2))
        return int(fj[k] * nx + fi[k])

    def point(self, node: int) -> np.ndarray:
        j, i = divmod(int(node), self.shape[1])
        return np.array([self.x[i], self.y[j]])

    def visible(self, p: np.ndarray, q: np.ndarray) -> bool:
        """True when the segment p-q stays in free cells."""
        n = max(2, int(np.hypot(*(q - p)) / (0.5 * min(self.res))) + 1)
        s = np.linspace(0.0, 1.0, n)[:, None]
        pts = p + s * (q - p)
        i = np.clip(np.rint((pts[:, 0] - self.x[0]) / self.res[0]).astype(int), 0,
                    self.shape[1] - 1)
        j = np.clip(np.rint((pts[:, 1] - self.y[0]) / self.res[1]).astype(int), 0,
                    self.shape[0] - 1)
        return not self.blocked[j, i].any()

    def shortest_path(self, start: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Waypoints (m, 2) from ``start`` to ``target``: Dijkstra, then string pulling."""
        s, t = self.node(start), self.node(target)
        _, pred = dijkstra(self.graph, directed=False, indices=t, return_predecessors=True)
        if s != t and pred[s] < 0:
            raise UavflowError(f"no free path from {start.tolist()} to {target.tolist()}")
        nodes = [s]
        while nodes[-1] != t:
            nodes.append(int(pred[nodes[-1]]))
        pts = [np.asarray(start, float)] + [self.point(k) for k in nodes] + [
            np.asarray(target, float)]
        pulled = [pts[0]]
        i = 0
        while i < len(pts) - 1:
            j = len(pts) - 1
            while j > i + 1 and not self.visible(pts[i], pts[j]):
                j -= 1
            pulled.append(pts[j])
            i = j
        return np.array(pulled)


def _densify(path: np.ndarray, spacing: float) -> np.ndarray:
    out = [path[:1]]
    for p, q in zip(path[:-1], path[1:], strict=True):
        n = max(1, int(math.ceil(np.hypot(*(q - p)) / spacing)))
        out.append(p + np.linspace(0, 1, n + 1)[1:, None] * (q - p))
    return np.concatenate(out)


class PlannerPolicy:
    """Shortest path on the inflated occupancy grid, tracked by pure pursuit (flow-unaware)."""

    name = "planner"

    def __init__(self, grid: OccupancyGrid, controller: TrackingController, speed: float,
                 lookahead: float = 1.5, sampler: FlowSampler | None = None) -> None:
        self.grid = grid
        self.sampler = sampler
        self.controller = controller
        self.speed = speed
        self.lookahead = lookahead
        self.paths: list[np.ndarray] = []
        self.progress = np.zeros(0, dtype=np.int64)
        self.spacing = 0.5 * min(grid.res)

    def reset(self, num_envs: int) -> None:
        self.paths = [np.zeros((1, 2))] * num_envs
        self.progress = np.zeros(num_envs, dtype=np.int64)

    def observe(self, reward: np.ndarray, terminated: np.ndarray, truncated: np.ndarray) -> None:
        del reward, terminated, truncated

    def act(self, obs: np.ndarray, state: FlightState, episode_start: np.ndarray) -> PilotOutput:
        del obs
        aims = np.empty_like(state.position)
        ahead = int(math.ceil(self.lookahead / self.spacing))
        for j in range(state.position.shape[0]):
            if episode_start[j]:
                waypoints = self.grid.shortest_path(state.position[j], state.target[j])
                self.paths[j] = _densify(waypoints, self.spacing)
                self.progress[j] = 0
            pts = self.paths[j]
            # Closest path point at or after the progress so far (a window keeps it local).
            lo = int(self.progress[j])
            win = pts[lo:lo + 4 * ahead + 1]
            k = lo + int(np.argmin(np.sum((win - state.position[j]) ** 2, axis=1)))
            self.progress[j] = k
            aims[j] = pts[min(k + ahead, len(pts) - 1)]
        if self.sampler is not None:  # track the ground velocity (as from GPS)
            u, v = self.sampler.velocity(state.position[:, 0], state.position[:, 1], state.time)
            state = replace(state, velocity=state.velocity + np.stack([u, v], axis=1))
        return PilotOutput(self.controller(state, _towards(state.position, aims, self.speed)))


def make_baseline(name: str, env: Any, speed: float | None = None, margin: float = 0.3,
                  resolution: float = 0.05) -> StraightPolicy | PlannerPolicy:
    """The baseline ``name`` for a :class:`~uavflow.envs.UrbanFlowVectorEnv` (or, only
    ``straight``, the 3D one); cruise ``speed`` defaults to :data:`CRUISE_FRACTION` of the
    env's (horizontal) speed cap."""
    core = env.core
    cfg = env.config
    controller = TrackingController(cfg.accel_max, cfg.angular_accel_max, core.dt)
    speed = CRUISE_FRACTION * core.speed_cap if speed is None else speed
    if isinstance(core, EnvCore3D):
        if name != "straight":
            raise UavflowError(f"the {name} baseline does not fly the 3D env yet (straight "
                               "does)")
        return StraightPolicy(TrackingController3D(controller, cfg.vertical_accel_max), speed)
    if name == "straight":
        return StraightPolicy(controller, speed)
    if name == "planner":
        return PlannerPolicy(OccupancyGrid(env.flow, resolution, margin), controller, speed,
                             sampler=FlowSampler(env.flow, core.time_mode))
    raise UavflowError(f"unknown baseline {name!r}; choose one of {', '.join(BASELINES)}")
