"""Running mean/std observation normaliser, saved with the model (float64 statistics)."""

from __future__ import annotations

import numpy as np
import torch


def as_numpy(x) -> np.ndarray:
    """A numpy view of a checkpointed array (saved as a tensor) or array-like."""
    return x.numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


class RunningNormalizer:
    """Normalise observations by running mean and variance (parallel Welford/Chan update).

    ``enabled=False`` makes it the identity while keeping the same interface.
    """

    def __init__(self, dim: int, enabled: bool = True, clip: float = 10.0, eps: float = 1e-8):
        self.enabled = enabled
        self.clip = clip
        self.eps = eps
        self.mean = np.zeros(dim, dtype=np.float64)
        self.var = np.ones(dim, dtype=np.float64)
        self.count = 0.0

    def update(self, batch: np.ndarray) -> None:
        if not self.enabled:
            return
        batch = np.asarray(batch, dtype=np.float64).reshape(-1, self.mean.size)
        n = batch.shape[0]
        if n == 0:
            return
        b_mean, b_var = batch.mean(0), batch.var(0)
        total = self.count + n
        delta = b_mean - self.mean
        self.mean = self.mean + delta * (n / total)
        self.var = (self.var * self.count + b_var * n + delta**2 * (self.count * n / total)) / total
        self.count = total

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Normalised float32 copy of ``obs`` (any leading shape)."""
        if not self.enabled:
            return np.asarray(obs, dtype=np.float32)
        z = (np.asarray(obs, dtype=np.float64) - self.mean) / np.sqrt(self.var + self.eps)
        return np.clip(z, -self.clip, self.clip).astype(np.float32)

    def state_dict(self) -> dict:
        return {"mean": self.mean.copy(), "var": self.var.copy(), "count": float(self.count),
                "enabled": self.enabled, "clip": self.clip, "eps": self.eps}

    def load_state_dict(self, state: dict) -> None:
        self.mean = as_numpy(state["mean"]).astype(np.float64)
        self.var = as_numpy(state["var"]).astype(np.float64)
        self.count = float(state["count"])
        self.enabled = bool(state["enabled"])
        self.clip = float(state["clip"])
        self.eps = float(state["eps"])
