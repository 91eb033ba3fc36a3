"""Checkpoint files: ``torch.save`` of plain containers, tensors and numbers only.

Numpy arrays become tensors on the way out (``torch.load(weights_only=True)`` refuses numpy
objects), so every checkpoint loads without unpickling code. Writes are atomic.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from uavflow.errors import ConfigError
from uavflow.io import atomic_path

FORMAT = "uavflow-checkpoint/1"


def _plain(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj).copy())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(_plain(v) for v in obj)
    return obj


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` (plus the format tag) to ``path`` atomically."""
    with atomic_path(path, suffix=".tmp") as tmp:
        torch.save({"format": FORMAT, **_plain(payload)}, tmp)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint; a missing, truncated or foreign file is a ConfigError."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"checkpoint {path} does not exist")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for damaged files
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"checkpoint {path} is damaged: {msg}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ConfigError(f"checkpoint {path} is not a {FORMAT} file")
    return data
