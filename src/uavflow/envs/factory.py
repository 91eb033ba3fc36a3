"""The env factory: the batched env an env config is for, on a 2D or a 3D flow record or on
one split of a city family."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym

from uavflow.envs.config import EnvConfig
from uavflow.envs.config3d import EnvConfig3D
from uavflow.envs.layouts import FamilyFlow, is_manifest
from uavflow.envs.zermelo import ZermeloConfig, ZermeloVectorEnv
from uavflow.errors import ConfigError
from uavflow.flow.dataset import FlowField, FlowField3D, is_volume, open_flow, open_flow3d

AnyFlow = FlowField | FlowField3D | FamilyFlow


def open_any_flow(path: str | Path, split: str = "train", record: str = "train") -> AnyFlow:
    """Open and validate a 2D or a 3D (volume) flow record, whichever the file is; a family
    manifest (``.json``) as its ``split``'s layouts on their ``record``."""
    if is_manifest(path):
        return FamilyFlow(path, split, record)
    return open_flow3d(path) if is_volume(path) else open_flow(path)


def make_env(flow: AnyFlow | str, env_config: EnvConfig | EnvConfig3D | ZermeloConfig,
             num_envs: int) -> gym.vector.VectorEnv:
    """The batched env the config is for: Zermelo for a ZermeloConfig, the 3D urban env for
    an EnvConfig3D (on a 3D record), else urban (on a 2D one)."""
    if isinstance(flow, str):
        flow = open_any_flow(flow)
    volume = isinstance(flow, FlowField3D)
    if isinstance(flow, FamilyFlow) and not isinstance(env_config, EnvConfig):
        raise ConfigError(f"a city family ({flow.path}) flies the 2D urban env; this run's "
                          f"env is {type(env_config).__name__}")
    if isinstance(env_config, EnvConfig3D):
        if not volume:
            raise ConfigError("env_kind 'urban3d' needs a 3D flow record (dims time, z, y, x; "
                              "`uavflow flow generate urban3d` writes one)")
        from uavflow.envs.urban3d import UrbanFlow3DVectorEnv

        return UrbanFlow3DVectorEnv(num_envs, flow, env_config)
    if volume:
        raise ConfigError(f"{flow.path or 'the flow'} is a 3D record: fly it with "
                          "--set env_kind=urban3d, or fly its 2D slice (the *_slice.nc "
                          "record written beside it)")
    if isinstance(env_config, ZermeloConfig):
        return ZermeloVectorEnv(num_envs, flow, env_config)
    from uavflow.envs import UrbanFlowVectorEnv

    return UrbanFlowVectorEnv(num_envs, flow, env_config)


__all__ = ["AnyFlow", "make_env", "open_any_flow"]
