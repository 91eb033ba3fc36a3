"""The 3D urban navigation environment, one UAV at a time and natively batched."""

from __future__ import annotations

from typing import Any, ClassVar

from gymnasium.vector import AutoresetMode

from uavflow.envs.config3d import EnvConfig3D
from uavflow.envs.core3d import EnvCore3D, FlowLike3D
from uavflow.envs.kernel import OUTCOME_CODES
from uavflow.envs.render import check_render_mode
from uavflow.envs.urban import UrbanFlowEnv
from uavflow.envs.vector import UrbanFlowVectorEnv
from uavflow.errors import UavflowError


def _no_renderer(owner: str) -> None:
    raise UavflowError(f"{owner} has no renderer yet")


class UrbanFlow3DEnv(UrbanFlowEnv):
    r"""
    ## Description

    The paper's navigation task in three dimensions (the next step its conclusion names):
    a UAV, a mass point, flies from a random start to a random target through a
    time-resolved 3D flow past wall-mounted buildings (boxes on the ground). Coordinates
    as the records': x streamwise, y vertical (ground at ``y = ymin``), z spanwise. The
    state is position, heading ``psi`` (yaw in the horizontal x-z plane, horizontal
    direction ``(cos psi, sin psi)`` in (x, z)), the UAV's own (air-relative) velocity
    ``v = (vx, vy, vz)`` and yaw rate ``omega``:

        dx/dt = v + v_flow(x, t),   d(vx, vz)/dt = a (cos psi, sin psi),  dvy/dt = a_y,
        dpsi/dt = omega,            domega/dt = omega_dot,

    integrated by classical RK4 (``substeps`` per agent step) with the flow sampled at
    every stage, trilinear in space and linear in time (:mod:`uavflow.envs.dynamics3d`).
    After each RK4 step the horizontal airspeed ``|(vx, vz)|`` is capped at
    ``speed_cap_factor * flow_speed`` (1.4 v_ref, the 2D cap) and the vertical one
    ``|vy|`` at ``vertical_speed_cap_factor * flow_speed`` (0.7 v_ref), v_ref the record's
    robust top speed (``FlowField3D.v_ref``). The flow never appears in the observation.

    The ``body`` preset (config ``body``, :class:`~uavflow.envs.config3d.BodyConfig`)
    replaces the mass point by a body of mass m, drag coefficient C_d and frontal area A:
    ``v`` is then the ground velocity, ``dx/dt = v``, and ``dv/dt = (a cos psi, a_y,
    a sin psi) - kappa |v - v_flow| (v - v_flow)``, ``kappa = rho C_d A h / (2 m)`` (the
    actions are thrust per unit mass; ``a_y`` beyond the weight); no speed caps, the drag
    bounds the speed (terminal airspeed ``sqrt(T / (m kappa))``).

    ## Action Space

    ``Box([-3, -pi/4, -3], [3, pi/4, 3], (3,), float32)``:

    | Num | Action                                     | Min   | Max  |
    |-----|--------------------------------------------|-------|------|
    | 0   | acceleration ``a`` along the heading       | -3    | 3    |
    | 1   | yaw acceleration ``omega_dot``             | -pi/4 | pi/4 |
    | 2   | vertical acceleration ``a_y``              | -3    | 3    |

    (bounds ``accel_max``, ``angular_accel_max``, ``vertical_accel_max``). Actions outside
    the box are clipped; NaN or inf raise :class:`~uavflow.errors.UavflowError`.

    ## Observation Space

    ``Box((16,), float32)`` (``(23,)`` with ``sensors.motion``), not normalised:

    | Num   | Observation                                                  | Min   | Max       |
    |-------|--------------------------------------------------------------|-------|-----------|
    | 0     | heading ``psi``, wrapped to [-pi, pi)                        | -pi   | pi        |
    | 1     | azimuth of the target relative to the heading                | -pi   | pi        |
    | 2     | elevation of the target seen from the UAV                    | -pi/2 | pi/2      |
    | 3     | distance to the target                                       | 0     | f32 max   |
    | 4-12  | horizontal range finders, azimuth 2 pi k / 9, k = -4..4      | 0     | range     |
    | 13-14 | range finders straight ahead, inclined up / down (30 deg)    | 0     | range     |
    | 15    | range finder straight down                                   | 0     | range     |

    Index 8 (k = 0) looks straight ahead; k > 0 turns towards increasing psi. Rays are
    cast analytically against the boxes, and against the ground when ``sensors.ground``
    (:mod:`uavflow.envs.sensors3d`); a ray that sees nothing reads the sensor range (2).
    With ``sensors.motion`` (``default``) seven more, in the heading frame (forward,
    lateral towards increasing psi, up): airspeed (16-18, bounded by the caps), ground
    velocity ``v + v_flow`` (19-21, unbounded) and the yaw rate (22).

    ## Rewards

    The 2D terms (:class:`~uavflow.envs.config.RewardConfig`, same weights) generalised, as
    :mod:`uavflow.envs.kernel3d` states: transition ``8 (d_prev - d)`` on the 3D distance;
    obstacle ``-3 exp(-25 d_min)`` over all 12 rays; free space ``+0.2`` when the ray
    ahead sees nothing within 2.0, otherwise best direction ``zeta cos(beta_best)`` over
    the horizontal fan; control ``0.3/(1 + |a| + |a_y| + |omega_dot|) - 0.2 (|a| + |a_y|)
    - 0.5 |omega_dot|``; step ``-0.2``; energy ``-0.2 |v|`` (3D airspeed); terminal ``+50``
    success, ``-60`` crash, ``-20`` out of bounds, 0 timeout.

    ## Starting State

    Start uniform in ``start_volume`` x (-1.8, -1.0), y (0.2, 1.0), z (-0.5, 0.5) (before
    the first building, in its shadow), target uniform in ``target_volume`` x (2.2, 3.8),
    same y and z (behind the second), heading ``~ U(-pi/4, pi/4)``, horizontal velocity
    ``initial_speed`` (0) along it, ``vy = omega = 0``, the start frame uniform over
    ``start_frames`` (as in 2D). Both volumes must lie inside the domain, above the ground,
    and clear of every building (else :class:`~uavflow.errors.ConfigError`). Draws are a
    function of (seed, episode index) only, as in 2D; ``reset`` options ``start`` and
    ``target`` (x, y, z), ``heading`` and ``frame`` fix an episode explicitly.

    ## Episode End

    Judged on the straight segment of the step, by what it meets first (ties in this
    order), the 2D rule (:func:`~uavflow.envs.kernel.first_event`):

    1. crash (terminated): a building or the ground;
    2. out_of_bounds (terminated): another face of the domain, when the step ends outside;
    3. success (terminated): the ball of ``target_radius`` (0.2) around the target, also
       when the segment passes through it;
    4. timeout (truncated): none of these, and ``max_steps`` (100) steps taken.

    ## Info

    As :class:`~uavflow.envs.urban.UrbanFlowEnv` (``reward_terms``; at the end
    ``outcome``, ``episode_return``, ``episode_length``, ``energy``, ``path_length``,
    ``flight_time``; on reset ``seed``, ``episode_index``, ``start``, ``target``,
    ``start_frame``), with 3D positions.

    ## Arguments

    ```python
    import gymnasium as gym
    import uavflow
    env = gym.make("uavflow/UrbanFlow3D-v0", flow="urban3d_train.nc", config="default")
    ```

    - ``flow``: path of a 3D flow file (the contract's volume extension) or a
      :class:`~uavflow.flow.dataset.FlowField3D` (required: there is no built-in 3D record).
    - ``config``: an :class:`~uavflow.envs.config3d.EnvConfig3D`, a dict of it, or a
      preset name (``"paper"``, ``"default"``, ``"body"``; None = ``"default"``).

    ## Rendering

    None yet: :meth:`render` raises :class:`~uavflow.errors.UavflowError` (a render mode is
    accepted at construction, as SB3's ``make_vec_env`` passes one).

    ## Vectorized environment

    ``gym.make_vec("uavflow/UrbanFlow3D-v0", num_envs=N,
    vectorization_mode="vector_entry_point")`` gives :class:`UrbanFlow3DVectorEnv`, one
    compiled loop over N UAVs; its sub-environment i reproduces this env seeded with i's
    seed, bit for bit.

    ## Version History

    * v0: initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": [], "render_fps": 10}

    def __init__(self, flow: FlowLike3D = None, config: EnvConfig3D | dict | str | None = None,
                 render_mode: str | None = None) -> None:
        # A render mode is accepted (SB3's make_vec_env asks for "rgb_array" by default)
        # but render() refuses until there is a 3D renderer.
        self.render_mode = check_render_mode("UrbanFlow3DEnv", render_mode)
        self._attach(EnvCore3D(1, flow, config))
        self._renderer = None

    def render(self) -> None:  # type: ignore[override]
        """Refused: there is no 3D renderer yet."""
        _no_renderer("UrbanFlow3DEnv")


class UrbanFlow3DVectorEnv(UrbanFlowVectorEnv):
    """``num_envs`` copies of :class:`UrbanFlow3DEnv` stepped by one compiled kernel, with
    the conventions of :class:`~uavflow.envs.vector.UrbanFlowVectorEnv` (NEXT_STEP
    autoreset, seeding ``s + i``, ``reset_mask``, vector infos, :data:`OUTCOME_CODES`)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": [], "render_fps": 10,
                                          "autoreset_mode": AutoresetMode.NEXT_STEP}
    outcome_names: ClassVar[dict[int, str]] = OUTCOME_CODES

    def __init__(self, num_envs: int, flow: FlowLike3D = None,
                 config: EnvConfig3D | dict | str | None = None,
                 render_mode: str | None = None) -> None:
        self._attach(EnvCore3D(num_envs, flow, config))
        self.render_mode = check_render_mode("UrbanFlow3DVectorEnv", render_mode)
        self._renderer = None

    def render(self) -> None:  # type: ignore[override]
        """Refused: there is no 3D renderer yet."""
        _no_renderer("UrbanFlow3DVectorEnv")
