"""What the evaluator flies (a *pilot*): the protocol, the true-state view baselines read,
and the wrapper that turns a trained policy into a pilot."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from uavflow.envs.kernel import F_OM, F_T, F_TH, F_TX, F_TY, F_VX, F_VY, F_X, F_Y


@dataclass(frozen=True)
class FlightState:
    """The true state of N UAVs (units of h and h/U_inf), as the evaluator reads it."""

    position: np.ndarray  # (n, 2)
    heading: np.ndarray  # (n,)
    velocity: np.ndarray  # (n, 2), the UAV's own (air-relative) velocity
    omega: np.ndarray  # (n,)
    target: np.ndarray  # (n, 2)
    time: np.ndarray  # (n,) flow time


@dataclass(frozen=True)
class PilotOutput:
    """Actions in env units (n, 2), and the policy's mean and std of each action (in the
    policy's unit action space) when it is a stochastic policy that exposes them."""

    action: np.ndarray
    mean: np.ndarray | None = None
    std: np.ndarray | None = None


class Pilot(Protocol):
    """What the evaluator flies: learned policies and baselines alike."""

    name: str

    def reset(self, num_envs: int) -> None: ...

    def act(self, obs: np.ndarray, state: FlightState,
            episode_start: np.ndarray) -> PilotOutput: ...

    def observe(self, reward: np.ndarray, terminated: np.ndarray,
                truncated: np.ndarray) -> None: ...


def read_state(env: Any) -> FlightState:
    """The true state of every sub-env of an :class:`~uavflow.envs.UrbanFlowVectorEnv`
    (a read-only view, copied from the state array its kernel steps)."""
    fs = env.core.fs
    return FlightState(
        position=fs[:, [F_X, F_Y]].copy(), heading=fs[:, F_TH].copy(),
        velocity=fs[:, [F_VX, F_VY]].copy(), omega=fs[:, F_OM].copy(),
        target=fs[:, [F_TX, F_TY]].copy(), time=fs[:, F_T].copy())




class LearnedPilot:
    """A trained policy (``uavflow.agents.base.Policy``) flying deterministically (the mean
    action) or stochastically; reports the policy's mean and std when it exposes them."""

    def __init__(self, policy: Any, deterministic: bool = True, name: str = "policy") -> None:
        self.policy = policy
        self.deterministic = deterministic
        self.name = name

    def reset(self, num_envs: int) -> None:
        self.policy.reset(num_envs)

    def act(self, obs: np.ndarray, state: FlightState, episode_start: np.ndarray) -> PilotOutput:
        del state, episode_start  # the policy tracks episode starts itself (observe)
        action = np.asarray(self.policy.act(obs, deterministic=self.deterministic))
        mean, std = getattr(self.policy, "last_mean", None), getattr(self.policy, "last_std", None)
        return PilotOutput(action, None if mean is None else np.asarray(mean),
                           None if std is None else np.asarray(std))

    def observe(self, reward: np.ndarray, terminated: np.ndarray, truncated: np.ndarray) -> None:
        self.policy.observe(reward, terminated, truncated)
