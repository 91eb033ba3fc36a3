"""``load_checkpoint`` on damaged and foreign files: say what is wrong, never how to load
the file unsafely (issue #11)."""

from __future__ import annotations

import pickle
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from uavflow.errors import ConfigError
from uavflow.runs.checkpoint import FORMAT, load_checkpoint, save_checkpoint


class Foreign:
    """A class of someone else's: torch pickles it by reference."""


@pytest.fixture
def real(tmp_path) -> Path:
    path = tmp_path / "last.pt"
    save_checkpoint(path, {"net": {"w": np.arange(2000, dtype=np.float32)}, "env_steps": 80})
    return path


def refusal(path: Path) -> str:
    """The message of the ConfigError that loading ``path`` raises, checked for safety."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing from torch leaks out as a warning either
        with pytest.raises(ConfigError) as info:
            load_checkpoint(path)
    msg = str(info.value)
    assert "weights_only" not in msg and "arbitrary code" not in msg, msg
    assert "\n" not in msg and "\x1b" not in msg and str(path) in msg, msg
    return msg


def test_a_real_checkpoint_round_trips(real):
    data = load_checkpoint(real)
    assert data["format"] == FORMAT and data["env_steps"] == 80
    assert torch.equal(data["net"]["w"], torch.arange(2000, dtype=torch.float32))


def test_empty_file(tmp_path):
    path = tmp_path / "empty.pt"
    path.touch()
    assert "is damaged: the file is empty" in refusal(path)


@pytest.mark.parametrize("keep", [10, 100, 0.5, -10])
def test_truncated_checkpoint(real, keep):
    data = real.read_bytes()
    n = int(len(data) * keep) if isinstance(keep, float) else keep % len(data)
    real.write_bytes(data[:n])
    msg = refusal(real)
    assert "is damaged: the file is truncated" in msg and f"{n:,} bytes" in msg, msg


def test_random_bytes(tmp_path):
    path = tmp_path / "noise.pt"
    path.write_bytes(b"\x00" + np.random.default_rng(0).bytes(4096))
    assert "is not a uavflow checkpoint (not a PyTorch checkpoint file)" in refusal(path)


@pytest.mark.parametrize("obj, name", [
    (Foreign(), "Foreign"),
    ({"format": FORMAT, "agent": Foreign()}, "Foreign"),
    (np.zeros(3), "numpy"),
])
def test_torch_file_with_foreign_objects(tmp_path, obj, name):
    path = tmp_path / "foreign.pt"
    torch.save(obj, path)
    msg = refusal(path)
    assert "is not a uavflow checkpoint: it holds a pickled" in msg and name in msg, msg


def test_plain_pickle(tmp_path):
    path = tmp_path / "plain.pt"
    path.write_bytes(pickle.dumps({"format": FORMAT, "agent": Foreign()}))
    assert "not a uavflow checkpoint (a plain Python pickle" in refusal(path)


@pytest.mark.parametrize("obj", [{"net": torch.zeros(2)}, [1, 2], torch.zeros(3)])
def test_torch_file_without_the_format_tag(tmp_path, obj):
    path = tmp_path / "other.pt"
    torch.save(obj, path)
    assert f"without the {FORMAT!r} format tag" in refusal(path)


def test_another_format_version(tmp_path):
    path = tmp_path / "future.pt"
    torch.save({"format": "uavflow-checkpoint/99"}, path)
    assert "has format 'uavflow-checkpoint/99'" in refusal(path)


def test_missing_file(tmp_path):
    assert "does not exist" in refusal(tmp_path / "nope.pt")
