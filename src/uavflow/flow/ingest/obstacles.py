"""Solid mask and axis-aligned obstacle rectangles on the output grid."""

from __future__ import annotations

import numpy as np

from uavflow.flow.dataset import shapes_mask


def rectangles_from_mask(x: np.ndarray, y: np.ndarray, solid: np.ndarray) -> np.ndarray:
    """Cover the solid nodes exactly by axis-aligned rectangles ``(n, 4)``.

    Rows of the mask are scanned bottom to top; a run of solid nodes that repeats
    unchanged on the next row extends its rectangle, so a staircased shape gives
    one rectangle per step and a building gives one. Each rectangle reaches half a
    cell past its outer solid nodes (the wall lies between a solid and a fluid
    node), clipped to the grid.
    """
    solid = np.asarray(solid, bool)
    ny, _ = solid.shape
    dx, dy = float(np.diff(x).mean()), float(np.diff(y).mean())
    boxes: list[tuple[int, int, int, int]] = []
    open_runs: dict[tuple[int, int], int] = {}
    for j in range(ny + 1):
        runs: set[tuple[int, int]] = set()
        if j < ny:
            row = np.concatenate([[False], solid[j], [False]]).astype(np.int8)
            edges = np.diff(row)
            runs = set(zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1,
                           strict=True))
        for run in [r for r in open_runs if r not in runs]:
            boxes.append((run[0], run[1], open_runs.pop(run), j - 1))
        for run in runs:
            open_runs.setdefault(run, j)
    out = np.array([[max(x[i0] - dx / 2, x[0]), min(x[i1] + dx / 2, x[-1]),
                     max(y[j0] - dy / 2, y[0]), min(y[j1] + dy / 2, y[-1])]
                    for i0, i1, j0, j1 in sorted(boxes, key=lambda b: (b[0], b[2]))],
                   dtype=np.float64)
    return out.reshape(-1, 4)


def snap_to_boxes(solid: np.ndarray, fill: float = 0.8) -> np.ndarray:
    """Replace each connected solid region that fills at least ``fill`` of its bounding
    box by the box (a hole in a scattered point cloud is only known to within the point
    spacing, which nibbles at its corners)."""
    from scipy import ndimage

    solid = np.asarray(solid, bool)
    labels, n = ndimage.label(solid)
    out = solid.copy()
    for k, box in enumerate(ndimage.find_objects(labels), start=1):
        if box is not None and (labels[box] == k).mean() >= fill:
            out[box] = True
    return out


def solid_and_obstacles(x: np.ndarray, y: np.ndarray, outside: np.ndarray,
                        given: np.ndarray | None, snap: bool = False
                        ) -> tuple[np.ndarray, np.ndarray]:
    """The solid mask (nodes outside the data, and inside given obstacles) and the
    obstacles (the given ones, or rectangles detected from the mask, after
    :func:`snap_to_boxes` when ``snap``)."""
    solid = np.asarray(outside, bool).copy()
    if given is not None and len(given):
        given = np.asarray(given, np.float64).reshape(-1, 4)
        solid |= shapes_mask(x, y, given)
        return solid.astype(np.uint8), given
    if snap:
        solid = snap_to_boxes(solid)
    return solid.astype(np.uint8), rectangles_from_mask(x, y, solid)
