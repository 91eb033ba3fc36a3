"""Checkpoint files: ``torch.save`` of plain containers, tensors and numbers only.

Numpy arrays become tensors on the way out (``torch.load(weights_only=True)`` refuses numpy
objects), so every checkpoint loads without unpickling code. Writes are atomic.
"""

from __future__ import annotations

import re
import warnings
import zipfile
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
    """Read a checkpoint; a missing, empty, truncated or foreign file is a ConfigError.

    The file is only ever unpickled with ``weights_only=True``, and the error says what is
    wrong with it, never torch's advice to load it unsafely.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"checkpoint {path} does not exist")
    if path.stat().st_size == 0:
        raise ConfigError(f"checkpoint {path} is damaged: the file is empty (0 bytes)")
    try:
        with warnings.catch_warnings():  # e.g. torch's note on an unusual pickle protocol
            warnings.simplefilter("ignore")
            data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds; its text is no help (or unsafe)
        raise ConfigError(f"checkpoint {path} {_unreadable(path, exc)}") from None
    if not isinstance(data, dict) or "format" not in data:
        raise ConfigError(f"checkpoint {path} is not a uavflow checkpoint (a PyTorch file "
                          f"without the {FORMAT!r} format tag)")
    if data["format"] != FORMAT:
        raise ConfigError(f"checkpoint {path} has format {data['format']!r}; this uavflow "
                          f"reads {FORMAT!r}")
    return data


def _unreadable(path: Path, exc: Exception) -> str:
    """Why torch could not read ``path``, as the rest of "checkpoint PATH ...".

    uavflow always writes torch's zip format holding tensors, numbers and containers only.
    """
    refused = re.search(r"Unsupported global: GLOBAL ([\w.]+)", str(exc))
    if refused:  # the weights-only unpickler met a class or function
        return (f"is not a uavflow checkpoint: it holds a pickled {refused.group(1)} object, "
                f"and uavflow checkpoints hold only tensors, numbers and containers")
    with path.open("rb") as f:
        head = f.read(4)
    size = f"{path.stat().st_size:,} bytes"
    if head == b"PK\x03\x04":
        if not zipfile.is_zipfile(path):
            return f"is damaged: the file is truncated ({size}, cut off in writing or copying)"
        return f"is damaged or not a PyTorch checkpoint (a zip archive torch cannot read, {size})"
    if head[:1] == b"\x80":  # the PROTO opcode that starts a pickle
        return "is not a uavflow checkpoint (a plain Python pickle, not a PyTorch checkpoint)"
    return "is not a uavflow checkpoint (not a PyTorch checkpoint file)"
