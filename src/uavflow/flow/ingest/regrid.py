"""Interpolation onto a regular grid with weights computed once per mesh.

A :class:`GridInterpolator` is a sparse matrix from the source values (nodal
values of spectral elements, or scattered points) to the grid nodes, plus the
mask of grid nodes that lie outside the source mesh (the holes where the
buildings are). The mesh does not move over a series, so one interpolator
serves every snapshot and applying it is a sparse mat-vec.

- :func:`sem_interpolator`: spectral elements (2D, or a 3D slice): each grid
  node is located in an element by Newton iteration on the isoparametric map
  and gets that element's tensor-product Lagrange weights (spectral accuracy).
- :func:`scattered_interpolator`: any point cloud: Delaunay triangles with
  barycentric weights; triangles much longer than the local point spacing
  span a hole and count as outside.
- :func:`grid_permutation`: points that already are the target grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from uavflow.flow.ingest.errors import IngestError
from uavflow.flow.ingest.gll import gll_points, lagrange

_PAIR_CHUNK = 16384


@dataclass(frozen=True)
class GridInterpolator:
    """Sparse map ``matrix`` (ngrid x nsource) onto a ``(ny, nx)`` grid; ``outside``
    marks grid nodes no source value reaches (their interpolated value is 0)."""

    matrix: sp.csr_matrix
    outside: np.ndarray

    def __call__(self, values: np.ndarray) -> np.ndarray:
        out = self.matrix @ np.asarray(values, dtype=np.float64).reshape(-1)
        return out.reshape(self.outside.shape).astype(np.float32)


def regular_axis(lo: float, hi: float, n: int | None, d: float | None, name: str) -> np.ndarray:
    """``n`` nodes from ``lo`` to ``hi`` inclusive, or nodes ``d`` apart from ``lo``."""
    if not hi > lo:
        raise IngestError(f"empty {name} range [{lo:.6g}, {hi:.6g}]")
    if n is not None:
        if n < 2:
            raise IngestError(f"the grid needs at least 2 nodes along {name}, got {n}")
        return np.linspace(lo, hi, n)
    assert d is not None
    if d <= 0:
        raise IngestError(f"grid spacing along {name} must be positive, got {d}")
    count = int(np.floor((hi - lo) / d * (1 + 1e-9))) + 1
    if count < 2:
        raise IngestError(f"grid spacing {d:.6g} is larger than the {name} range "
                          f"[{lo:.6g}, {hi:.6g}]")
    return lo + d * np.arange(count)


def _candidate_pairs(lo: np.ndarray, hi: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray,
                                                                                 np.ndarray]:
    i0 = np.searchsorted(axis, lo, side="left")
    i1 = np.searchsorted(axis, hi, side="right")
    return i0, np.maximum(i1 - i0, 0)


def sem_interpolator(xe: np.ndarray, ye: np.ndarray, gx: np.ndarray, gy: np.ndarray,
                     tol: float = 1e-7) -> GridInterpolator:
    """Interpolator from nodal values on 2D spectral elements ``(nel, nb, na)`` (GLL
    nodes, ``a`` the fast index) to the grid ``gx`` x ``gy``."""
    xe = np.asarray(xe, np.float64)
    ye = np.asarray(ye, np.float64)
    nel, nb, na = xe.shape
    ra, rb = gll_points(na), gll_points(nb)
    ex0, ex1 = xe.min(axis=(1, 2)), xe.max(axis=(1, 2))
    ey0, ey1 = ye.min(axis=(1, 2)), ye.max(axis=(1, 2))
    size = np.maximum(ex1 - ex0, ey1 - ey0)
    pad = 0.05 * size + 1e-12  # curved edges bulge a little past the nodes
    ix0, cx = _candidate_pairs(ex0 - pad, ex1 + pad, gx)
    iy0, cy = _candidate_pairs(ey0 - pad, ey1 + pad, gy)
    count = cx * cy
    total = int(count.sum())
    elem = np.repeat(np.arange(nel), count)
    local = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
    gi = ix0[elem] + local % np.maximum(cx[elem], 1)
    gj = iy0[elem] + local // np.maximum(cx[elem], 1)

    nx = gx.size
    keep_grid, keep_elem, keep_r, keep_s, keep_score = [], [], [], [], []
    for start in range(0, total, _PAIR_CHUNK):
        sl = slice(start, start + _PAIR_CHUNK)
        e, px, py = elem[sl], gx[gi[sl]], gy[gj[sl]]
        r, s, ok = _locate(xe[e], ye[e], px, py, ra, rb, size[e], tol)
        score = np.maximum(np.abs(r), np.abs(s))
        keep_grid.append((gj[sl] * nx + gi[sl])[ok])
        keep_elem.append(e[ok])
        keep_r.append(r[ok])
        keep_s.append(s[ok])
        keep_score.append(score[ok])
    g = np.concatenate(keep_grid) if keep_grid else np.zeros(0, np.int64)
    e = np.concatenate(keep_elem) if keep_elem else np.zeros(0, np.int64)
    r = np.concatenate(keep_r) if keep_r else np.zeros(0)
    s = np.concatenate(keep_s) if keep_s else np.zeros(0)
    score = np.concatenate(keep_score) if keep_score else np.zeros(0)
    # One element per grid node: the one holding it most in its interior.
    order = np.lexsort((score, g))
    g, e, r, s = g[order], e[order], r[order], s[order]
    first = np.ones(g.size, bool)
    first[1:] = g[1:] != g[:-1]
    g, e = g[first], e[first]
    r, s = np.clip(r[first], -1, 1), np.clip(s[first], -1, 1)

    la, lb = lagrange(r, na), lagrange(s, nb)
    w = (lb[:, :, None] * la[:, None, :]).reshape(g.size, nb * na)
    cols = e[:, None] * (nb * na) + np.arange(nb * na)[None, :]
    ngrid = gy.size * nx
    rows = np.repeat(g, nb * na)
    matrix = sp.csr_matrix((w.ravel(), (rows, cols.ravel())), shape=(ngrid, nel * nb * na))
    outside = np.ones(ngrid, bool)
    outside[g] = False
    return GridInterpolator(matrix, outside.reshape(gy.size, nx))


def _locate(x: np.ndarray, y: np.ndarray, px: np.ndarray, py: np.ndarray, ra: np.ndarray,
            rb: np.ndarray, size: np.ndarray, tol: float,
            iters: int = 25) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference coordinates (r, s) of points (px, py) in elements (P, nb, na) by Newton
    iteration on the isoparametric map; ``ok`` where the point lies in the element."""
    na, nb = ra.size, rb.size
    d2 = (x - px[:, None, None]) ** 2 + (y - py[:, None, None]) ** 2
    near = np.argmin(d2.reshape(len(px), -1), axis=1)
    r, s = ra[near % na].copy(), rb[near // na].copy()
    active = np.arange(len(px))
    for _ in range(iters):
        xa_, ya_ = x[active], y[active]
        la, dla = lagrange(r[active], na, deriv=True)
        lb, dlb = lagrange(s[active], nb, deriv=True)
        xa, ya = (xa_ @ la[:, :, None])[..., 0], (ya_ @ la[:, :, None])[..., 0]
        xda, yda = (xa_ @ dla[:, :, None])[..., 0], (ya_ @ dla[:, :, None])[..., 0]
        fx = (xa * lb).sum(1) - px[active]
        fy = (ya * lb).sum(1) - py[active]
        xr, yr = (xda * lb).sum(1), (yda * lb).sum(1)
        xs, ys = (xa * dlb).sum(1), (ya * dlb).sum(1)
        det = xr * ys - xs * yr
        det = np.where(det == 0, 1e-300, det)
        r_new = np.clip(r[active] - (ys * fx - xs * fy) / det, -1.5, 1.5)
        s_new = np.clip(s[active] - (xr * fy - yr * fx) / det, -1.5, 1.5)
        step = np.maximum(np.abs(r_new - r[active]), np.abs(s_new - s[active]))
        r[active], s[active] = r_new, s_new
        # Converged, or pinned far outside the element: stop iterating on it.
        far = np.maximum(np.abs(r_new), np.abs(s_new)) >= 1.5
        active = active[(step > 1e-14) & ~far]
        if active.size == 0:
            break
    la, lb = lagrange(r, na), lagrange(s, nb)
    fx = ((x @ la[:, :, None])[..., 0] * lb).sum(1) - px
    fy = ((y @ la[:, :, None])[..., 0] * lb).sum(1) - py
    inside = (np.abs(r) <= 1 + tol) & (np.abs(s) <= 1 + tol)
    ok = inside & (np.hypot(fx, fy) <= 1e-6 * size)
    return r, s, ok


def scattered_interpolator(px: np.ndarray, py: np.ndarray, gx: np.ndarray, gy: np.ndarray,
                           hole_factor: float = 2.5) -> GridInterpolator:
    """Linear (barycentric, Delaunay) interpolator from scattered points to the grid.

    A triangle whose longest edge exceeds ``hole_factor`` times the local point
    spacing (the smallest distance of its vertices to their 8th nearest neighbour)
    spans a hole in the point cloud: grid nodes in it are outside. Near the corners
    of a hole this is only right to within the point spacing.
    """
    from scipy.spatial import Delaunay, QhullError, cKDTree

    pts = np.column_stack([px, py]).astype(np.float64)
    if pts.shape[0] < 3:
        raise IngestError(f"need at least 3 points to interpolate, got {pts.shape[0]}")
    try:
        tri = Delaunay(pts)
    except QhullError as exc:
        raise IngestError(f"cannot triangulate the input points (are they collinear?): "
                          f"{str(exc).splitlines()[0]}") from None
    k = min(9, pts.shape[0])
    spacing = cKDTree(pts).query(pts, k=k)[0][:, -1]
    corners = pts[tri.simplices]  # (nt, 3, 2)
    edges = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).max(axis=1)
    hole = edges > hole_factor * spacing[tri.simplices].min(axis=1)

    gxx, gyy = np.meshgrid(gx, gy)
    grid = np.column_stack([gxx.ravel(), gyy.ravel()])
    simplex = tri.find_simplex(grid, tol=1e-9 * float(np.ptp(pts, axis=0).max()))
    inside = simplex >= 0
    inside[inside] &= ~hole[simplex[inside]]
    rows = np.nonzero(inside)[0]
    tr = tri.transform[simplex[rows]]
    b = np.einsum("nij,nj->ni", tr[:, :2], grid[rows] - tr[:, 2])
    w = np.clip(np.column_stack([b, 1 - b.sum(axis=1)]), 0, 1)
    w /= w.sum(axis=1, keepdims=True)
    cols = tri.simplices[simplex[rows]]
    matrix = sp.csr_matrix((w.ravel(), (np.repeat(rows, 3), cols.ravel())),
                           shape=(grid.shape[0], pts.shape[0]))
    return GridInterpolator(matrix, (~inside).reshape(gy.size, gx.size))


def grid_axes(px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The axes (x, y) when the points are exactly a regular tensor grid, else None."""
    ext = max(float(np.ptp(px)), float(np.ptp(py)), 1e-300)
    qx = np.round(np.asarray(px) / (1e-6 * ext))
    qy = np.round(np.asarray(py) / (1e-6 * ext))
    ux, ix = np.unique(qx, return_inverse=True)
    uy, iy = np.unique(qy, return_inverse=True)
    if ux.size < 2 or uy.size < 2 or ux.size * uy.size != len(px):
        return None
    if np.unique(iy * ux.size + ix).size != len(px):
        return None
    x = np.bincount(ix, weights=px) / np.bincount(ix)
    y = np.bincount(iy, weights=py) / np.bincount(iy)
    for a in (x, y):
        d = np.diff(a)
        if np.max(np.abs(d - d.mean())) > 1e-5 * abs(d.mean()):
            return None
    return x, y


def grid_permutation(px: np.ndarray, py: np.ndarray, gx: np.ndarray,
                     gy: np.ndarray) -> GridInterpolator:
    """Interpolator that only reorders points lying on the grid ``gx`` x ``gy``."""
    ix = np.clip(np.searchsorted(gx, px - 1e-7 * np.ptp(gx)), 0, gx.size - 1)
    iy = np.clip(np.searchsorted(gy, py - 1e-7 * np.ptp(gy)), 0, gy.size - 1)
    rows = iy * gx.size + ix
    n = gx.size * gy.size
    matrix = sp.csr_matrix((np.ones(len(px)), (rows, np.arange(len(px)))), shape=(n, len(px)))
    outside = np.ones(n, bool)
    outside[rows] = False
    return GridInterpolator(matrix, outside.reshape(gy.size, gx.size))
