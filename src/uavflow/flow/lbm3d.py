"""A 3D lattice-Boltzmann (D3Q19) channel solver: the scheme of :mod:`uavflow.flow.lbm` in 3D.

Axes as in the paper: x streamwise, y vertical (ground at row 0), z spanwise. The
state is ``f[19, nz, ny, nx]`` on cell centres, lattice units; one time step is a
*pull* stream followed by the collision, fused in one pass.

The scheme is the 2D one on the D3Q19 lattice: He-Luo incompressible equilibrium,
regularised collision (non-equilibrium part projected on the second Hermite
moment) with the Smagorinsky relaxation time of :func:`uavflow.flow.lbm.smagorinsky_tau`,
half-way bounce-back on solids and the ground, a free-slip (specular) or no-slip
top, inlet and outlet ghost columns at equilibrium (inflow profile and column 0's
density; density 1 and the last column's velocity), and the outflow sponge (a
per-cell ``tau0`` and a relaxation towards the inflow equilibrium). Spanwise sides
(the first and last z plane) are free-slip (specular reflection in z) or periodic.

One kernel, numba, serial (``parallel=False``): every cell is computed from the
previous state only, so the result does not depend on the order of the loops.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from uavflow.errors import ConfigError
from uavflow.flow.lbm import (
    EDGE,
    FLUID,
    SOLID,
    SPONGE,
    THIRD,
    TOPS,
    _field,
    he_luo_equilibrium,
    smag_coeff,
    smagorinsky_tau,
)

# D3Q19: rest, the 6 faces, the 12 edges (in +/- pairs).
_C = ((0, 0, 0),
      (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1),
      (1, 1, 0), (-1, -1, 0), (1, -1, 0), (-1, 1, 0),
      (1, 0, 1), (-1, 0, -1), (1, 0, -1), (-1, 0, 1),
      (0, 1, 1), (0, -1, -1), (0, 1, -1), (0, -1, 1))
Q = len(_C)
CX = tuple(c[0] for c in _C)
CY = tuple(c[1] for c in _C)
CZ = tuple(c[2] for c in _C)
W = (1 / 3,) + (1 / 18,) * 6 + (1 / 36,) * 12
OPP = tuple(_C.index((-a, -b, -c)) for a, b, c in _C)
MIRROR_Y = tuple(_C.index((a, -b, c)) for a, b, c in _C)  # specular reflection at the top
MIRROR_Z = tuple(_C.index((a, b, -c)) for a, b, c in _C)  # ... at a free-slip side
SIDES = ("free-slip", "periodic")


def cell_kinds3d(solid: np.ndarray, sponge: np.ndarray | None = None,
                 periodic: bool = False) -> np.ndarray:
    """``(nz, ny, nx)`` uint8 kinds (FLUID, SPONGE, EDGE, SOLID): EDGE where a pull source
    is solid or off the lattice (in z, off means nothing when the span is periodic)."""
    solid = np.asarray(solid, dtype=bool)
    nz, ny, nx = solid.shape
    pad = np.ones((nz + 2, ny + 2, nx + 2), dtype=bool)
    pad[1:-1, 1:-1, 1:-1] = solid
    if periodic:
        pad[0, 1:-1, 1:-1] = solid[-1]
        pad[-1, 1:-1, 1:-1] = solid[0]
    edge = np.zeros_like(solid)
    for q in range(1, Q):
        edge |= pad[1 - CZ[q]: 1 - CZ[q] + nz, 1 - CY[q]: 1 - CY[q] + ny,
                    1 - CX[q]: 1 - CX[q] + nx]
    kinds = np.full(solid.shape, FLUID, dtype=np.uint8)
    if sponge is not None:
        kinds[np.asarray(sponge) > 0] = SPONGE
    kinds[edge] = EDGE
    kinds[solid] = SOLID
    return kinds


def equilibrium3d(rho: np.ndarray, ux: np.ndarray, uy: np.ndarray, uz: np.ndarray) -> np.ndarray:
    """He-Luo incompressible equilibrium ``(19, *shape)``."""
    return he_luo_equilibrium(rho, (ux, uy, uz), (CX, CY, CZ), W)


# -- numba kernel -----------------------------------------------------------------------

_JIT = {"cache": True, "fastmath": False, "error_model": "numpy"}


@njit(**_JIT, inline="always")
def _feq(q: int, rho: float, ux: float, uy: float, uz: float) -> float:
    cu = CX[q] * ux + CY[q] * uy + CZ[q] * uz
    return W[q] * (rho + 3.0 * cu + 4.5 * cu * cu - 1.5 * (ux * ux + uy * uy + uz * uz))


@njit(**_JIT)
def _ghost(fin, q, z, y, inlet, uin_x, uin_y, ramp):
    """Population ``q`` of the inlet (``inlet``) or outlet ghost cell at (z, y)."""
    col = 0 if inlet else fin.shape[3] - 1
    rho = 0.0
    jx = 0.0
    jy = 0.0
    jz = 0.0
    for p in range(Q):
        fp = fin[p, z, y, col]
        rho += fp
        jx += CX[p] * fp
        jy += CY[p] * fp
        jz += CZ[p] * fp
    if inlet:
        return _feq(q, rho, ramp * uin_x[y], ramp * uin_y[y], 0.0)
    return _feq(q, 1.0, jx, jy, jz)


@njit(**_JIT, inline="always")
def _pull_edge(fin, kind, q, k, j, i, uin_x, uin_y, ramp, top_noslip, periodic):
    """Population ``q`` streamed into fluid cell (k, j, i) with the boundary rules."""
    nz, ny, nx = kind.shape
    zs = k - CZ[q]
    ys = j - CY[q]
    xs = i - CX[q]
    if ys < 0:  # ground: half-way bounce-back
        return fin[OPP[q], k, j, i]
    src = q
    if ys >= ny:
        if top_noslip:
            return fin[OPP[q], k, j, i]
        src = MIRROR_Y[src]
        ys = ny - 1
    if zs < 0 or zs >= nz:
        if periodic:
            zs = zs + nz if zs < 0 else zs - nz
        else:
            src = MIRROR_Z[src]
            zs = 0 if zs < 0 else nz - 1
    if xs < 0:
        return _ghost(fin, src, zs, ys, True, uin_x, uin_y, ramp)
    if xs >= nx:
        return _ghost(fin, src, zs, ys, False, uin_x, uin_y, ramp)
    if kind[zs, ys, xs] == SOLID:
        return fin[OPP[q], k, j, i]
    return fin[src, zs, ys, xs]


@njit(**_JIT, inline="always")
def _collide(fo, c, f0, f1, f2, f3, f4, f5, f6, f7, f8, f9, f10, f11, f12, f13, f14,
             f15, f16, f17, f18, tau0, c_smag):
    """Regularised BGK + Smagorinsky of the pulled populations into cell ``c`` of ``fo``
    (the state flattened to ``(19, cells)``).

    Written out per population (the order of :data:`_C`): the generic loop over the
    lattice measured about twice slower."""
    sx = f1 + f2 + f7 + f8 + f9 + f10 + f11 + f12 + f13 + f14  # sum of cx^2 f
    sy = f3 + f4 + f7 + f8 + f9 + f10 + f15 + f16 + f17 + f18
    sz = f5 + f6 + f11 + f12 + f13 + f14 + f15 + f16 + f17 + f18
    rho = f0 + (f1 + f2) + (f3 + f4) + (f5 + f6) + (sx - f1 - f2) + (f15 + f16 + f17 + f18)
    ux = (f1 - f2) + (f7 - f8) + (f9 - f10) + (f11 - f12) + (f13 - f14)
    uy = (f3 - f4) + (f7 - f8) - (f9 - f10) + (f15 - f16) + (f17 - f18)
    uz = (f5 - f6) + (f11 - f12) - (f13 - f14) + (f15 - f16) - (f17 - f18)
    # Non-equilibrium second moment (Pi - Pi_eq), Pi_eq = rho/3 I + u u.
    r3 = rho * THIRD
    nxx = sx - r3 - ux * ux
    nyy = sy - r3 - uy * uy
    nzz = sz - r3 - uz * uz
    nxy = (f7 + f8) - (f9 + f10) - ux * uy
    nxz = (f11 + f12) - (f13 + f14) - ux * uz
    nyz = (f15 + f16) - (f17 + f18) - uy * uz
    tau = tau0
    if c_smag > 0.0:
        tau = smagorinsky_tau(tau0, c_smag, np.sqrt(
            nxx * nxx + nyy * nyy + nzz * nzz + 2.0 * (nxy * nxy + nxz * nxz + nyz * nyz)))
    a = 4.5 * (1.0 - 1.0 / tau)
    usq = 1.5 * (ux * ux + uy * uy + uz * uz)
    tr = (nxx + nyy + nzz) * THIRD
    base = rho - usq
    # Rest population, then each +/- pair: W (rho + 3 c.u + 4.5 (c.u)^2 - usq + a (cc - I/3):Pi).
    fo[0, c] = W[0] * (base - a * tr)
    _pair(fo, 1, c, ux, base + a * (nxx - tr), W[1])
    _pair(fo, 3, c, uy, base + a * (nyy - tr), W[3])
    _pair(fo, 5, c, uz, base + a * (nzz - tr), W[5])
    dxy = a * (nxx + nyy - tr)
    _pair(fo, 7, c, ux + uy, base + dxy + 2.0 * a * nxy, W[7])
    _pair(fo, 9, c, ux - uy, base + dxy - 2.0 * a * nxy, W[9])
    dxz = a * (nxx + nzz - tr)
    _pair(fo, 11, c, ux + uz, base + dxz + 2.0 * a * nxz, W[11])
    _pair(fo, 13, c, ux - uz, base + dxz - 2.0 * a * nxz, W[13])
    dyz = a * (nyy + nzz - tr)
    _pair(fo, 15, c, uy + uz, base + dyz + 2.0 * a * nyz, W[15])
    _pair(fo, 17, c, uy - uz, base + dyz - 2.0 * a * nyz, W[17])


@njit(**_JIT, inline="always")
def _pair(fo, q, c, cu, even, w):
    """Populations ``q`` (velocity c, ``cu = c.u``) and ``q + 1`` (velocity -c) from the
    part ``even`` that is the same for both."""
    even = even + 4.5 * cu * cu
    fo[q, c] = w * (even + 3.0 * cu)
    fo[q + 1, c] = w * (even - 3.0 * cu)


@njit(**_JIT, inline="always")
def _absorb(fo, c, sig, target):
    for q in range(Q):
        fo[q, c] += sig * (target[q] - fo[q, c])


@njit(**_JIT)
def _interior_run(fi, fo, tau0, sponge, k, j, i0, i1, rk, rzm, rzp, nx, c_smag, absorb, target):
    """Cells i0..i1-1 of row (k, j), all interior: plain pulls. ``fi``/``fo`` are the
    states flattened to ``(19, cells)``; ``rk``, ``rzm``, ``rzp`` the flat offsets of row j
    in the planes k, k - 1 and k + 1 (wrapped when the span is periodic)."""
    for i in range(i0, i1):
        c = rk + i
        _collide(fo, c, fi[0, c], fi[1, c - 1], fi[2, c + 1], fi[3, c - nx], fi[4, c + nx],
                 fi[5, rzm + i], fi[6, rzp + i], fi[7, c - nx - 1], fi[8, c + nx + 1],
                 fi[9, c + nx - 1], fi[10, c - nx + 1], fi[11, rzm + i - 1],
                 fi[12, rzp + i + 1], fi[13, rzp + i - 1], fi[14, rzm + i + 1],
                 fi[15, rzm + i - nx], fi[16, rzp + i + nx], fi[17, rzp + i - nx],
                 fi[18, rzm + i + nx], tau0[k, j, i], c_smag)
        if absorb:
            _absorb(fo, c, sponge[k, j, i], target)


@njit(**_JIT)
def _edge_cell(fin, fo, kind, tau0, sponge, k, j, i, c, uin_x, uin_y, ramp, c_smag, target,
               top_noslip, periodic, fl):
    """A fluid cell next to a boundary or solid: pulls with the boundary rules."""
    for q in range(1, Q):
        fl[q] = _pull_edge(fin, kind, q, k, j, i, uin_x, uin_y, ramp, top_noslip, periodic)
    _collide(fo, c, fin[0, k, j, i], fl[1], fl[2], fl[3], fl[4], fl[5], fl[6], fl[7],
             fl[8], fl[9], fl[10], fl[11], fl[12], fl[13], fl[14], fl[15], fl[16], fl[17],
             fl[18], tau0[k, j, i], c_smag)
    if sponge[k, j, i] > 0.0:
        _absorb(fo, c, sponge[k, j, i], target)


@njit(**_JIT)
def _kernel(fin, fout, kind, tau0, sponge, uin_x, uin_y, ramp, c_smag, top_noslip, periodic):
    nz, ny, nx = kind.shape
    fi = fin.reshape((Q, nz * ny * nx))
    fo = fout.reshape((Q, nz * ny * nx))
    fl = np.empty(Q)  # the pulled populations of an edge cell
    target = np.empty(Q)  # the sponge's equilibrium on the row
    for k in range(nz):
        zm = (k - 1) % nz
        zp = (k + 1) % nz
        for j in range(ny):
            tux = ramp * uin_x[j]
            for q in range(Q):
                target[q] = _feq(q, 1.0, tux, 0.0, 0.0)
            rk = (k * ny + j) * nx
            rzm = (zm * ny + j) * nx
            rzp = (zp * ny + j) * nx
            i = 0
            while i < nx:
                kd = kind[k, j, i]
                if kd <= SPONGE:
                    end = i + 1
                    while end < nx and kind[k, j, end] == kd:
                        end += 1
                    _interior_run(fi, fo, tau0, sponge, k, j, i, end, rk, rzm, rzp, nx, c_smag,
                                  kd == SPONGE, target)
                    i = end
                    continue
                if kd == EDGE:
                    _edge_cell(fin, fo, kind, tau0, sponge, k, j, i, rk + i, uin_x, uin_y, ramp,
                               c_smag, target, top_noslip, periodic, fl)
                i += 1


def step(
    fin: np.ndarray, fout: np.ndarray, kind: np.ndarray, tau0: np.ndarray, sponge: np.ndarray,
    uin_x: np.ndarray, uin_y: np.ndarray, ramp: float, smagorinsky: float, top_noslip: bool,
    periodic: bool,
) -> None:
    """One fused stream+collide step from ``fin`` into ``fout`` (solid cells untouched)."""
    _kernel(fin, fout, kind, tau0, sponge, uin_x, uin_y, float(ramp), smag_coeff(smagorinsky),
            bool(top_noslip), bool(periodic))


# -- the solver object ------------------------------------------------------------------


class D3Q19Channel:
    """A D3Q19 channel: state, geometry and boundary data.

    ``solid`` is a boolean ``(nz, ny, nx)`` mask of obstacle cells; ``tau0`` the BGK
    relaxation time (scalar or per cell, > 0.5); ``inflow`` the inlet velocity
    ``(ux, uy)`` per row y, each ``(ny,)``, lattice units (uniform across the span);
    ``sides`` the spanwise boundaries, free-slip or periodic.
    """

    def __init__(
        self,
        solid: np.ndarray,
        tau0: float | np.ndarray,
        inflow: tuple[np.ndarray, np.ndarray],
        *,
        smagorinsky: float = 0.0,
        sponge: float | np.ndarray = 0.0,
        top: str = "free-slip",
        sides: str = "free-slip",
    ) -> None:
        solid = np.asarray(solid, dtype=bool)
        if solid.ndim != 3 or min(solid.shape) < 3:
            raise ConfigError(f"lattice must be 3D with at least 3 cells a side, got {solid.shape}")
        if top not in TOPS:
            raise ConfigError(f"top boundary must be one of {TOPS}, got {top!r}")
        if sides not in SIDES:
            raise ConfigError(f"spanwise sides must be one of {SIDES}, got {sides!r}")
        nz, ny, nx = solid.shape
        self.shape = (nz, ny, nx)
        self.tau0 = _field(tau0, self.shape)
        if np.any(self.tau0 <= 0.5):
            raise ConfigError("relaxation time must exceed 0.5 (positive viscosity)")
        self.sponge = _field(sponge, self.shape)
        if np.any((self.sponge < 0) | (self.sponge > 1)):
            raise ConfigError("sponge strength must lie in [0, 1]")
        self.periodic = sides == "periodic"
        self.kind = cell_kinds3d(solid, self.sponge, self.periodic)
        self.uin_x = _field(inflow[0], (ny,))
        self.uin_y = _field(inflow[1], (ny,))
        self.smagorinsky = float(smagorinsky)
        self.top_noslip = top == "no-slip"
        zero = np.zeros(self.shape)
        self.f = equilibrium3d(np.ones(self.shape), zero, zero, zero)
        self._g = self.f.copy()
        self.steps = 0

    @property
    def solid(self) -> np.ndarray:
        return self.kind == SOLID

    @property
    def nbytes(self) -> int:
        """Bytes of the state and the per-cell fields."""
        return sum(a.nbytes for a in (self.f, self._g, self.tau0, self.sponge, self.kind))

    def initialise(self, ux: np.ndarray, uy: np.ndarray, uz: np.ndarray,
                   rho: np.ndarray | float = 1.0) -> None:
        """Set the state to equilibrium at the given fields (velocity 0 in solids)."""
        fluid = ~self.solid
        rho = np.broadcast_to(np.asarray(rho, np.float64), self.shape)
        self.f = equilibrium3d(rho, *(np.where(fluid, a, 0.0) for a in (ux, uy, uz)))
        self._g = self.f.copy()

    def step(self, n: int = 1, ramp: float = 1.0) -> None:
        """Advance ``n`` time steps with the inflow scaled by ``ramp``."""
        for _ in range(n):
            step(self.f, self._g, self.kind, self.tau0, self.sponge, self.uin_x, self.uin_y,
                 ramp, self.smagorinsky, self.top_noslip, self.periodic)
            self.f, self._g = self._g, self.f
        self.steps += n

    def moments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Density and velocity ``(rho, ux, uy, uz)``, each ``(nz, ny, nx)``; 0 in solids."""
        f = self.f
        rho = f.sum(axis=0)
        solid = self.solid
        out = [rho]
        for c in (CX, CY, CZ):
            u = np.tensordot(np.asarray(c, np.float64), f, axes=1)
            u[solid] = 0.0
            out.append(u)
        return out[0], out[1], out[2], out[3]
