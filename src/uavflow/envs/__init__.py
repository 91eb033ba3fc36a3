"""Gymnasium environments: urban navigation and Zermelo (single and natively batched).

Importing this package registers the environments with Gymnasium by string
entry points, so it stays cheap (numba and the kernels load on first use):

- ``"uavflow/UrbanFlow-v0"``: :class:`UrbanFlowEnv`, with ``vector_entry_point``
  :class:`UrbanFlowVectorEnv` for ``gymnasium.make_vec(...,
  vectorization_mode="vector_entry_point")``.
- ``"uavflow/UrbanFlow3D-v0"``: :class:`uavflow.envs.urban3d.UrbanFlow3DEnv` (3D flight in a
  3D record), with ``vector_entry_point`` :class:`uavflow.envs.urban3d.UrbanFlow3DVectorEnv`.
- ``"uavflow/Zermelo-v0"``: :class:`uavflow.envs.zermelo.ZermeloEnv`, with
  ``vector_entry_point`` :class:`uavflow.envs.zermelo.ZermeloVectorEnv`.
"""

from __future__ import annotations

from typing import Any

from gymnasium.envs.registration import register, registry

_EXPORTS = {
    "UrbanFlowEnv": "uavflow.envs.urban",
    "UrbanFlowVectorEnv": "uavflow.envs.vector",
    "UrbanFlow3DEnv": "uavflow.envs.urban3d",
    "UrbanFlow3DVectorEnv": "uavflow.envs.urban3d",
    "EnvConfig3D": "uavflow.envs.config3d",
    "EnvConfig": "uavflow.envs.config",
    "RewardConfig": "uavflow.envs.config",
    "SensorConfig": "uavflow.envs.config",
    "Area": "uavflow.envs.config",
    "OUTCOMES": "uavflow.envs.kernel",
    "OUTCOME_CODES": "uavflow.envs.kernel",
    "TERMS": "uavflow.envs.reward",
}
__all__ = sorted(_EXPORTS)

_ENVS = {
    "uavflow/UrbanFlow-v0": ("uavflow.envs.urban:UrbanFlowEnv",
                             "uavflow.envs.vector:UrbanFlowVectorEnv"),
    "uavflow/UrbanFlow3D-v0": ("uavflow.envs.urban3d:UrbanFlow3DEnv",
                               "uavflow.envs.urban3d:UrbanFlow3DVectorEnv"),
    "uavflow/Zermelo-v0": ("uavflow.envs.zermelo:ZermeloEnv",
                           "uavflow.envs.zermelo:ZermeloVectorEnv"),
}

for _id, (_entry, _vector_entry) in _ENVS.items():
    if _id not in registry:
        # The env enforces its own step limit (config max_steps), so no TimeLimit wrapper.
        register(id=_id, entry_point=_entry, vector_entry_point=_vector_entry)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'uavflow.envs' has no attribute {name!r}")
