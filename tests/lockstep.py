"""A batched env and its single envs stepped in lock step, for the tests that check that
sub-env i of the batched env is the single env seeded with i's seed."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np


def habit_actions(rng: np.random.Generator, base: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Per-env habits plus noise, so that every outcome occurs within a few hundred steps."""
    return ((base + 0.3 * rng.uniform(-1, 1, base.shape)) * high).astype(np.float32)


def lockstep(venv: Any, singles: Sequence[Any], seed: int, steps: int, rng_seed: int
             ) -> Iterator[tuple[str, int, dict[str, Any], dict[str, Any], bool]]:
    """Reset ``venv`` with ``seed`` and single env i with ``seed + i``, then fly ``steps``
    steps of :func:`habit_actions` (``rng_seed``) in both, a single env reset where the
    batched one autoresets (NEXT_STEP). Asserts equal observations, rewards and end flags,
    and yields (``"reset"`` | ``"autoreset"`` | ``"step"``, i, the batched info, the single
    env's info, whether the episode ended) after each sub-env's reset or step."""
    obs, vinfo = venv.reset(seed=seed)
    for i, env in enumerate(singles):
        o, info = env.reset(seed=seed + i)
        np.testing.assert_array_equal(obs[i], o)
        yield "reset", i, vinfo, info, False
    rng = np.random.default_rng(rng_seed)
    high = venv.single_action_space.high
    base = rng.uniform([-0.1, -0.5], [0.5, 0.5], (len(singles), 2))
    pending = np.zeros(len(singles), dtype=bool)  # single env i must be reset (NEXT_STEP)
    for _ in range(steps):
        act = habit_actions(rng, base, high)
        obs, rew, term, trunc, info = venv.step(act)
        for i, env in enumerate(singles):
            if pending[i]:
                o, sinfo = env.reset()
                r, te, tr, kind = 0.0, False, False, "autoreset"
            else:
                o, r, te, tr, sinfo = env.step(act[i])
                kind = "step"
            np.testing.assert_array_equal(obs[i], o)
            assert rew[i] == r and term[i] == te and trunc[i] == tr
            pending[i] = te or tr
            yield kind, i, info, sinfo, bool(te or tr)
