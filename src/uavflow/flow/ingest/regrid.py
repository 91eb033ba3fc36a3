"""Interpolation onto a regular grid with weights computed once per mesh.

A :class:`GridInterpolator` is a sparse matrix from the source values (nodal
values of spectral elements, or scattered points) to the grid nodes, plus the
mask of grid nodes that lie outside the source mesh (the holes where the
buildings are). The mesh does not move over a series, so one interpolator
serves every snapshot and applying it is a sparse mat-vec.

- :func:`sem_interpolator`: spectral elements (2D, or a 3D slice): each grid
  node is located in an element by Newton iteration on the isoparametric map
  (:func:`locate_on_elements`, any dimension) and gets that element's
  tensor-product Lagrange weights (spectral accuracy).
- :func:`volume_interpolator`: the same for 3D elements onto a 3D grid; its
  :class:`VolumeInterpolator` keeps the weights per axis (3n per node, not the
  n^3 of a sparse row) and applies them by sum factorisation.
- :func:`scattered_interpolator`: any point cloud: Delaunay triangles with
  barycentric weights; triangles much longer than the local point spacing
  span a hole and count as outside.
- :func:`grid_permutation`: points that already are the target grid.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from uavflow.flow.ingest.errors import IngestError
from uavflow.flow.ingest.gll import gll_points, lagrange

_PAIR_CHUNK = 16384
_APPLY_VALUES = 1 << 21  # nodal values gathered per block when applying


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


def locate_on_elements(coords: Sequence[np.ndarray], axes: Sequence[np.ndarray],
                       tol: float = 1e-7, on_chunk: Callable[[int, int], None] | None = None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Find the grid nodes (tensor grid of ``axes``, x first) inside spectral elements.

    ``coords`` are the element node coordinates, one ``(nel, *[n] * d)`` array per axis
    (x first; the fast node index last), for d = 2 or 3. Returns the flat grid index of
    each node found (ascending, C order of the grid ``(..., y, x)``), the element holding
    it (the one holding it most in its interior), its reference coordinates ``(m, d)``
    (r along the fast index first), and the ``outside`` mask of the grid.
    ``on_chunk(done, total)`` reports progress over the candidate pairs.
    """
    xe = np.stack([np.asarray(c, np.float64) for c in coords], axis=1)  # (nel, d, n...)
    nel, d = xe.shape[:2]
    n = xe.shape[-1]
    if xe.shape[2:] != (n,) * d or len(axes) != d:
        raise IngestError(f"elements of {'x'.join(map(str, xe.shape[2:]))} nodes for a "
                          f"{len(axes)}D grid are not supported")
    lo, hi = xe.min(axis=tuple(range(2, 2 + d))), xe.max(axis=tuple(range(2, 2 + d)))
    size = (hi - lo).max(axis=1)
    pad = 0.05 * size[:, None] + 1e-12  # curved edges bulge a little past the nodes
    starts, counts = zip(*(_candidate_pairs(lo[:, a] - pad[:, 0], hi[:, a] + pad[:, 0], axes[a])
                           for a in range(d)), strict=True)
    count = np.prod(np.stack(counts), axis=0)
    total = int(count.sum())
    elem = np.repeat(np.arange(nel), count)
    local = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
    shape = tuple(a.size for a in axes[::-1])  # grid (..., y, x)
    gidx = np.zeros(total, np.int64)
    stride = 1
    for a in range(d):  # x is the fast grid index
        c = np.maximum(counts[a][elem], 1)
        gidx += (starts[a][elem] + local % c) * stride
        local //= c
        stride *= axes[a].size
    grid_pts = np.stack(np.unravel_index(gidx, shape)[::-1], axis=1)  # (total, d) indices
    nodes = gll_points(n)
    chunk = max(256, _PAIR_CHUNK * 100 // n ** d)
    keep: list[tuple[np.ndarray, ...]] = []
    for start in range(0, total, chunk):
        sl = slice(start, start + chunk)
        e = elem[sl]
        pts = np.stack([axes[a][grid_pts[sl, a]] for a in range(d)], axis=1)
        ref, ok = _locate(xe, e, pts, nodes, size[e], tol)
        keep.append((gidx[sl][ok], e[ok], ref[ok], np.abs(ref[ok]).max(axis=1)))
        if on_chunk is not None:
            on_chunk(min(start + chunk, total), total)
    g, e, ref, score = (np.concatenate(p) for p in zip(*keep, strict=True)) if keep else (
        np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, d)), np.zeros(0))
    order = np.lexsort((score, g))
    g, e, ref = g[order], e[order], ref[order]
    first = np.ones(g.size, bool)
    first[1:] = g[1:] != g[:-1]
    outside = np.ones(int(np.prod(shape)), bool)
    outside[g[first]] = False
    return g[first], e[first], np.clip(ref[first], -1, 1), outside.reshape(shape)


def sem_interpolator(xe: np.ndarray, ye: np.ndarray, gx: np.ndarray, gy: np.ndarray,
                     tol: float = 1e-7) -> GridInterpolator:
    """Interpolator from nodal values on 2D spectral elements ``(nel, nb, na)`` (GLL
    nodes, ``a`` the fast index) to the grid ``gx`` x ``gy``."""
    nel, nb, na = np.shape(xe)
    g, e, ref, outside = locate_on_elements((xe, ye), (gx, gy), tol)
    la, lb = lagrange(ref[:, 0], na), lagrange(ref[:, 1], nb)
    w = (lb[:, :, None] * la[:, None, :]).reshape(g.size, nb * na)
    cols = e[:, None] * (nb * na) + np.arange(nb * na)[None, :]
    rows = np.repeat(g, nb * na)
    matrix = sp.csr_matrix((w.ravel(), (rows, cols.ravel())),
                           shape=(outside.size, nel * nb * na))
    return GridInterpolator(matrix, outside)


@dataclass(frozen=True)
class VolumeInterpolator:
    """Tensor-product weights from nodal values on 3D spectral elements ``(nel, n, n, n)``
    to a ``(nz, ny, nx)`` grid, 3n per grid node instead of the n^3 of a sparse row.

    The grid nodes are grouped by element in batches of up to ``B``: batch ``k`` holds
    nodes ``rows[k]`` (flat grid indices, -1 in unused slots) of element
    ``batch_elem[k]``, with Lagrange weights ``weights[a][k]`` ``(B, n)`` along each
    element axis (fast first). Applying it gathers each element's values once per batch
    and contracts them by sum factorisation, one matrix product for the whole batch.
    """

    batch_elem: np.ndarray
    rows: np.ndarray
    weights: tuple[np.ndarray, np.ndarray, np.ndarray]
    outside: np.ndarray

    def __call__(self, values: np.ndarray) -> np.ndarray:
        nbatch, width = self.rows.shape
        n = self.weights[0].shape[-1]
        vals = np.asarray(values, dtype=np.float64).reshape(-1, n * n, n)
        out = np.zeros(self.outside.size, np.float64)
        wa, wb, wc = self.weights
        step = max(1, _APPLY_VALUES // (n ** 3 + n * n * width))
        for s in range(0, nbatch, step):
            sl = slice(s, s + step)
            t = vals[self.batch_elem[sl]] @ wa[sl].transpose(0, 2, 1)  # (m, nc*nb, B)
            t = t.reshape(-1, n, n, width)
            t = np.einsum("kcbs,ksb->ksc", t, wb[sl])  # (m, B, nc)
            r = np.einsum("ksc,ksc->ks", t, wc[sl])
            rows = self.rows[sl]
            used = rows >= 0
            out[rows[used]] = r[used]
        return out.reshape(self.outside.shape).astype(np.float32)


def volume_interpolator(xe: np.ndarray, ye: np.ndarray, ze: np.ndarray, gx: np.ndarray,
                        gy: np.ndarray, gz: np.ndarray, tol: float = 1e-7,
                        on_chunk: Callable[[int, int], None] | None = None
                        ) -> VolumeInterpolator:
    """Interpolator from nodal values on 3D spectral elements ``(nel, nc, nb, na)`` (GLL
    nodes, ``a`` the fast index) to the grid ``gx`` x ``gy`` x ``gz``."""
    nel, n = np.shape(xe)[0], np.shape(xe)[-1]
    g, e, ref, outside = locate_on_elements((xe, ye, ze), (gx, gy, gz), tol, on_chunk)
    order = np.argsort(e, kind="stable")
    g, e, ref = g[order], e[order], ref[order]
    counts = np.bincount(e, minlength=nel)
    used = max(1, int((counts > 0).sum()))
    # Batch width: about the nodes per element (a power of 2, 4 to 64).
    width = int(np.clip(2 ** round(np.log2(max(g.size / used, 1))), 4, 64))
    nbat = -(-counts // width)
    local = np.arange(g.size) - np.repeat(np.cumsum(counts) - counts, counts)
    batch = np.repeat(np.cumsum(nbat) - nbat, counts) + local // width
    slot = local % width
    total = int(nbat.sum())
    rows = np.full((total, width), -1, np.int64)
    rows[batch, slot] = g
    weights = []
    for a in range(3):
        w = np.zeros((total, width, n))
        w[batch, slot] = lagrange(ref[:, a], n)
        weights.append(w)
    return VolumeInterpolator(np.repeat(np.arange(nel), nbat), rows, tuple(weights),  # type: ignore[arg-type]
                              outside)


def _contract(a: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Contract the last axis of ``a`` ``(P, ..., n)`` with per-point ``f`` ``(P, n, k)``
    -> ``(P, ..., k)``."""
    # One matmul per point (not per row of a): far fewer, larger products.
    out = a.reshape(a.shape[0], -1, a.shape[-1]) @ f
    return out.reshape(*a.shape[:-1], f.shape[-1])


def _tensor_eval(xe: np.ndarray, lag: Sequence[np.ndarray], dlag: Sequence[np.ndarray]
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Value ``(P, d)`` and Jacobian ``(P, d, d)`` (d/dr_i in the last axis) of the
    isoparametric map of elements ``xe`` ``(P, d, n...)`` at reference points with Lagrange
    values ``lag[i]``/derivatives ``dlag[i]`` ``(P, n)`` along axis i (fast first)."""
    # Sum factorisation: contract the fast node axis first, carrying the undifferentiated
    # part and one part per derivative taken so far.
    both = _contract(xe, np.stack([lag[0], dlag[0]], axis=-1))  # (P, d, ..., 2)
    return _tensor_finish(both, lag, dlag)


def _batch_layout(which: np.ndarray, width: int = 32
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Group points by their element ``which`` into batches of up to ``width``: the
    element of each batch, and each point's batch and slot."""
    elems, count = np.unique(which, return_counts=True)
    nbat = -(-count // width)
    order = np.argsort(which, kind="stable")
    local = np.arange(which.size) - np.repeat(np.cumsum(count) - count, count)
    batch, slot = np.empty(which.size, np.int64), np.empty(which.size, np.int64)
    batch[order] = np.repeat(np.cumsum(nbat) - nbat, count) + local // width
    slot[order] = local % width
    return np.repeat(elems, nbat), batch, slot, width


def _tensor_eval_batched(xel: np.ndarray, layout: tuple[np.ndarray, np.ndarray, np.ndarray,
                                                        int],
                         lag: Sequence[np.ndarray], dlag: Sequence[np.ndarray]
                         ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_tensor_eval` for points in elements ``xel`` ``(nel, d, n...)`` grouped by
    :func:`_batch_layout`: the fast-axis contraction, the costly one, is one matrix product
    per batch, each element's nodes read once per batch instead of once per point."""
    elem, batch, slot, width = layout
    n = lag[0].shape[1]
    f = np.zeros((elem.size, n, 2, width))
    f[batch, :, 0, slot] = lag[0]
    f[batch, :, 1, slot] = dlag[0]
    x = xel[elem]
    t = x.reshape(elem.size, -1, n) @ f.reshape(elem.size, n, 2 * width)  # (nb, m, 2B)
    # Slots next to batches (one copy), so that each point's rows are one contiguous gather.
    t = t.reshape(elem.size, -1, 2, width).transpose(0, 3, 1, 2).reshape(-1, t.shape[1], 2)
    return _tensor_finish(t[batch * width + slot].reshape(batch.size, *x.shape[1:-1], 2),
                          lag, dlag)


def _tensor_finish(both: np.ndarray, lag: Sequence[np.ndarray], dlag: Sequence[np.ndarray]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The rest of :func:`_tensor_eval` after the fast axis (``both`` ``(P, d, ..., 2)``:
    value and derivative parts)."""
    d = len(lag)
    parts = [both[..., 0], both[..., 1]]
    for i in range(1, d):
        both = _contract(parts[0], np.stack([lag[i], dlag[i]], axis=-1))
        rest = [_contract(q, lag[i][..., None])[..., 0] for q in parts[1:]]
        parts = [both[..., 0], *rest, both[..., 1]]
    return parts[0], np.stack(parts[1:], axis=-1)


def _solve_small(jac: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve ``jac @ x = rhs`` for stacks of 2x2 or 3x3 systems by Cramer's rule (a
    singular system gives x = rhs)."""
    if jac.shape[-1] == 2:
        (a, b), (c, d) = jac[:, 0].T, jac[:, 1].T
        det = a * d - b * c
        x = np.stack([d * rhs[:, 0] - b * rhs[:, 1], a * rhs[:, 1] - c * rhs[:, 0]], axis=1)
    else:
        c0, c1, c2 = jac[:, :, 0], jac[:, :, 1], jac[:, :, 2]
        rows = np.stack([np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)], axis=1)
        det = (c0 * rows[:, 0]).sum(axis=1)
        x = (rows @ rhs[:, :, None])[..., 0]
    bad = det == 0
    x = x / np.where(bad, 1.0, det)[:, None]
    x[bad] = rhs[bad]
    return x


def _locate(xel: np.ndarray, which: np.ndarray, pts: np.ndarray, nodes: np.ndarray,
            size: np.ndarray, tol: float, iters: int = 25) -> tuple[np.ndarray, np.ndarray]:
    """Reference coordinates ``(P, d)`` of points ``pts`` ``(P, d)`` in elements
    ``xel[which]`` (``xel`` ``(nel, d, n...)``) by Newton iteration on the isoparametric
    map; ``ok`` where the point lies in the element."""
    npts, d = pts.shape
    n = nodes.size
    layout = _batch_layout(which)
    # Start from the nearest of (at most) 5 nodes per axis: Newton does the rest, and the
    # distances to all n^d nodes would cost more than the iterations.
    sub = np.unique(np.linspace(0, n - 1, min(n, 5)).round().astype(np.int64))
    coarse = xel[(slice(None), slice(None), *np.ix_(*(sub,) * d))][which]
    d2 = ((coarse - pts.reshape(npts, d, *(1,) * d)) ** 2).sum(axis=1).reshape(npts, -1)
    near = np.unravel_index(np.argmin(d2, axis=1), (sub.size,) * d)[::-1]  # fast first
    ref = np.stack([nodes[sub[k]] for k in near], axis=1)
    active = np.arange(npts)
    for _ in range(iters):
        # Evaluating a few converged points costs less than regrouping the active ones.
        full = 2 * active.size >= npts
        at = ref if full else ref[active]
        lag, dlag = zip(*(lagrange(at[:, i], n, deriv=True) for i in range(d)), strict=True)
        if full:
            val, jac = _tensor_eval_batched(xel, layout, lag, dlag)
            val, jac = val[active], jac[active]
        else:
            val, jac = _tensor_eval(xel[which[active]], lag, dlag)
        new = np.clip(ref[active] - _solve_small(jac, val - pts[active]), -1.5, 1.5)
        moved = np.abs(new - ref[active]).max(axis=1)
        ref[active] = new
        # Converged (to rounding: float32 node coordinates leave a jitter of ~1e-13 that
        # a tighter test would chase for every iteration), or pinned far outside the
        # element: stop iterating on it.
        far = np.abs(new).max(axis=1) >= 1.5
        active = active[(moved > 1e-12) & ~far]
        if active.size == 0:
            break
    lag, dlag = zip(*(lagrange(ref[:, i], n, deriv=True) for i in range(d)), strict=True)
    val = _tensor_eval_batched(xel, layout, lag, dlag)[0]
    miss = np.linalg.norm(val - pts, axis=1)
    ok = (np.abs(ref) <= 1 + tol).all(axis=1) & (miss <= 1e-6 * size)
    return ref, ok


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
