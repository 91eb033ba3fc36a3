"""Small synthetic flows with the paper's geometry, for tests and quick experiments.

:func:`paper_geometry_flow` builds a valid flow record (a :class:`FlowField`)
on the paper's domain x in [-2, 4], y in [0, 3] with its two buildings, in a
fraction of a second and a few MB, so environment and agent tests need not load
the built-in DNS stand-in.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from uavflow.flow.dataset import FlowField, make_flow_dataset, shapes_mask

#: The paper's buildings (xmin, xmax, ymin, ymax), lengths in h.
PAPER_BUILDINGS = np.array([[-0.25, 0.25, 0.0, 1.0], [1.25, 1.75, 0.0, 0.5]])
PAPER_DOMAIN = (-2.0, 4.0, 0.0, 3.0)


def paper_geometry_flow(
    kind: Literal["waves", "uniform", "still"] = "waves",
    *,
    frames: int = 24,
    dt: float = 0.0875,
    spacing: float = 0.1,
    u0: float = 1.0,
    v0: float = 0.0,
    amplitude: float = 0.4,
    buildings: bool = True,
) -> FlowField:
    """A synthetic record on the paper's domain, periodic in time (frame ``frames`` would be
    frame 0), so episodes of any length wrap around it.

    - ``"waves"``: ``u = u0 + A sin(2x - w1 t) cos(y)``, ``v = v0 + A cos(x + w2 t) sin(2y)``,
      smooth in space and time (0 inside the buildings), w1 and w2 the multiples of
      2 pi / (frames dt) nearest 3 and 2, so that the record is one period;
    - ``"uniform"``: ``(u0, v0)`` everywhere (0 inside the buildings);
    - ``"still"``: no flow.
    """
    xmin, xmax, ymin, ymax = PAPER_DOMAIN
    x = np.linspace(xmin, xmax, round((xmax - xmin) / spacing) + 1)
    y = np.linspace(ymin, ymax, round((ymax - ymin) / spacing) + 1)
    t = dt * np.arange(frames)
    T, Y, X = np.meshgrid(t, y, x, indexing="ij")
    if kind == "waves":
        w = 2 * np.pi / (frames * dt)  # the record is one period: it is periodic in time
        u = u0 + amplitude * np.sin(2 * X - max(1, round(3 / w)) * w * T) * np.cos(Y)
        v = v0 + amplitude * np.cos(X + max(1, round(2 / w)) * w * T) * np.sin(2 * Y)
    elif kind == "uniform":
        u, v = np.full(T.shape, u0), np.full(T.shape, v0)
    elif kind == "still":
        u, v = np.zeros(T.shape), np.zeros(T.shape)
    else:
        raise ValueError(f"unknown synthetic flow kind {kind!r}")
    obst = PAPER_BUILDINGS if buildings else np.zeros((0, 4))
    solid = shapes_mask(x, y, obst).astype(np.uint8)
    ds = make_flow_dataset(x, y, t, u, v, solid, obst, title=f"synthetic {kind} flow",
                           source="uavflow.envs.testing", provenance_json="{}",
                           periodic_time=True)
    return FlowField.from_dataset(ds)
