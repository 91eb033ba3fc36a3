"""Solid mask and axis-aligned obstacles (rectangles, or boxes in 3D) on the output grid."""

from __future__ import annotations

import numpy as np

from uavflow.flow.dataset import boxes_mask, shapes_mask


def _rectangle_indices(solid: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Index rectangles ``(i0, i1, j0, j1)`` (inclusive) covering a 2D mask exactly: rows
    are scanned bottom to top and a run of solid nodes that repeats unchanged on the next
    row extends its rectangle."""
    ny = solid.shape[0]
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
    return sorted(boxes, key=lambda b: (b[0], b[2]))


def _span(axis: np.ndarray, i0: int, i1: int) -> tuple[float, float]:
    # The wall lies half a cell past the outer solid nodes, clipped to the grid.
    d = float(np.diff(axis).mean())
    return max(axis[i0] - d / 2, axis[0]), min(axis[i1] + d / 2, axis[-1])


def rectangles_from_mask(x: np.ndarray, y: np.ndarray, solid: np.ndarray) -> np.ndarray:
    """Cover the solid nodes exactly by axis-aligned rectangles ``(n, 4)``.

    Rows of the mask are scanned bottom to top; a run of solid nodes that repeats
    unchanged on the next row extends its rectangle, so a staircased shape gives
    one rectangle per step and a building gives one. Each rectangle reaches half a
    cell past its outer solid nodes (the wall lies between a solid and a fluid
    node), clipped to the grid.
    """
    rects = _rectangle_indices(np.asarray(solid, bool))
    out = [(*_span(x, i0, i1), *_span(y, j0, j1)) for i0, i1, j0, j1 in rects]
    return np.array(out, dtype=np.float64).reshape(-1, 4)


def boxes_from_mask(x: np.ndarray, y: np.ndarray, z: np.ndarray, solid: np.ndarray
                    ) -> np.ndarray:
    """Cover the solid nodes of a ``(z, y, x)`` mask exactly by boxes ``(n, 6)`` = xmin,
    xmax, ymin, ymax, zmin, zmax: the rectangles of :func:`rectangles_from_mask` in each
    z layer, a rectangle that repeats unchanged in the next layer extending its box (one
    box per building, one per step of a staircase); walls half a cell past the nodes."""
    solid = np.asarray(solid, bool)
    boxes: list[tuple[int, int, int, int, int, int]] = []
    open_rects: dict[tuple[int, int, int, int], int] = {}
    for k in range(solid.shape[0] + 1):
        rects = set(_rectangle_indices(solid[k])) if k < solid.shape[0] else set()
        for r in [r for r in open_rects if r not in rects]:
            boxes.append((*r, open_rects.pop(r), k - 1))
        for r in rects:
            open_rects.setdefault(r, k)
    out = [(*_span(x, i0, i1), *_span(y, j0, j1), *_span(z, k0, k1))
           for i0, i1, j0, j1, k0, k1 in sorted(boxes, key=lambda b: (b[0], b[4], b[2]))]
    return np.array(out, dtype=np.float64).reshape(-1, 6)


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


def solid_and_boxes(x: np.ndarray, y: np.ndarray, z: np.ndarray, outside: np.ndarray,
                    given: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The 3D solid mask ``(z, y, x)`` (nodes outside the data, and inside given boxes)
    and the obstacle boxes (the given ones, or those detected from the mask)."""
    solid = np.asarray(outside, bool).copy()
    if given is not None and len(given):
        given = np.asarray(given, np.float64).reshape(-1, 6)
        solid |= boxes_mask(x, y, z, given)
        return solid.astype(np.uint8), given
    return solid.astype(np.uint8), boxes_from_mask(x, y, z, solid)
