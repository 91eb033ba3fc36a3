"""The plane z = z0 through 3D spectral elements, as 2D spectral elements.

Each element the plane crosses is cut along its family of GLL lines that runs
most nearly along z (for the extruded meshes of urban-flow runs, exactly its
z lines). On every such line the crossing parameter t solves
``sum_c L_c(t) z_c = z0`` (Newton, from the bracketing nodes); a node lying on
the plane is taken as it is. Fields are then interpolated along the lines with
the weights ``L_c(t)``: the slice of an element keeps the GLL nodes of its two
other directions, so the result is a set of 2D spectral elements that
:func:`uavflow.flow.ingest.regrid.sem_interpolator` regrids.
"""

from __future__ import annotations

import numpy as np

from uavflow.flow.ingest.errors import IngestError
from uavflow.flow.ingest.gll import gll_points, lagrange

# Field axes are (element, k, j, i); the cut axis goes last, the other two keep
# their order (slow, fast).
_TRANSPOSE = {1: (0, 2, 3, 1), 2: (0, 1, 3, 2), 3: (0, 1, 2, 3)}


class PlaneSlice:
    """Reusable operator: a 3D field ``(nel, lz, ly, lx)`` -> slice ``(nsel, nb, na)``."""

    def __init__(self, coords: np.ndarray, z0: float) -> None:
        coords = np.asarray(coords, dtype=np.float64)
        nel, ndim, lz, ly, lx = coords.shape
        if ndim != 3:
            raise IngestError("slicing needs 3D coordinates")
        if not lx == ly == lz:
            raise IngestError(f"3D elements of {lx}x{ly}x{lz} nodes are not supported "
                              "(Nek5000 uses lx1 = ly1 = lz1)")
        z = coords[:, 2]
        zmin, zmax = z.min(axis=(1, 2, 3)), z.max(axis=(1, 2, 3))
        span = float(zmax.max() - zmin.min())
        tol = 1e-6 * max(span, 1e-300)  # coordinates are often stored in float32
        hit = np.nonzero((zmin - tol <= z0) & (z0 <= zmax + tol))[0]
        if hit.size == 0:
            raise IngestError(f"the plane z = {z0:.6g} does not cut the mesh "
                              f"(z in [{zmin.min():.6g}, {zmax.max():.6g}]); choose --z0 inside")
        zh = z[hit]
        ext = np.stack([np.abs(np.diff(zh, axis=a)).mean(axis=(1, 2, 3)) for a in (1, 2, 3)], 1)
        axis = np.argmax(ext, axis=1) + 1
        n = lx
        nodes = gll_points(n)
        self.groups: list[tuple[np.ndarray, tuple[int, ...], np.ndarray]] = []
        for a in (1, 2, 3):
            sel = hit[axis == a]
            if sel.size == 0:
                continue
            zc = np.transpose(z[sel], _TRANSPOSE[a])  # (m, nb, na, nc)
            t = _crossing(zc, z0, nodes, tol)
            w = lagrange(t, n)  # (m, nb, na, nc)
            on_node = np.abs(zc - z0) <= tol
            snap = on_node.any(axis=-1)
            w[snap] = on_node[snap].astype(np.float64)
            w[snap] /= w[snap].sum(axis=-1, keepdims=True)
            self.groups.append((sel, _TRANSPOSE[a], w))
        self.elements = np.concatenate([g[0] for g in self.groups])
        self.shape = (n, n)

    def __call__(self, field: np.ndarray) -> np.ndarray:
        """Slice a field given on all elements ``(nel, lz, ly, lx)``."""
        return self.on_elements(field, self.elements)

    def on_elements(self, field: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Slice a field whose row ``rows[k]`` holds element ``self.elements[k]``
        (e.g. only the cut elements, in that order: pass ``np.arange(nsel)``)."""
        out = []
        start = 0
        for sel, perm, w in self.groups:
            part = np.transpose(field[rows[start:start + sel.size]], perm)
            out.append(np.einsum("ebac,ebac->eba", part, w))
            start += sel.size
        return np.concatenate(out)


def _crossing(zc: np.ndarray, z0: float, nodes: np.ndarray, tol: float) -> np.ndarray:
    """Parameter t in [-1, 1] where each GLL line (last axis) crosses z = z0."""
    n = nodes.size
    lo = np.minimum(zc[..., :-1], zc[..., 1:])
    hi = np.maximum(zc[..., :-1], zc[..., 1:])
    bracket = (lo - tol <= z0) & (z0 <= hi + tol)
    seg = np.where(bracket.any(axis=-1), np.argmax(bracket, axis=-1), 0)
    z_a = np.take_along_axis(zc, seg[..., None], -1)[..., 0]
    z_b = np.take_along_axis(zc, seg[..., None] + 1, -1)[..., 0]
    frac = np.clip(np.where(z_b != z_a, (z0 - z_a) / np.where(z_b != z_a, z_b - z_a, 1), 0), 0, 1)
    t = nodes[seg] + frac * (nodes[seg + 1] - nodes[seg])
    for _ in range(30):
        lag, dlag = lagrange(t, n, deriv=True)
        f = (lag * zc).sum(-1) - z0
        df = (dlag * zc).sum(-1)
        step = np.where(df != 0, f / np.where(df != 0, df, 1), 0)
        t = np.clip(t - step, -1, 1)
        if np.abs(step).max(initial=0) < 1e-14:
            break
    return t
