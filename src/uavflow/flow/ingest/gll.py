"""Gauss-Lobatto-Legendre points and Lagrange interpolation on them."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.polynomial import legendre as leg


@lru_cache(maxsize=32)
def gll_points(n: int) -> np.ndarray:
    """The ``n`` GLL points on [-1, 1]: the ends and the roots of P'_{n-1}."""
    if n < 2:
        raise ValueError("GLL needs at least 2 points")
    inner = leg.Legendre.basis(n - 1).deriv().roots().real
    # One Newton polish on P'_{n-1} for full double precision.
    c = np.zeros(n)
    c[-1] = 1.0
    d1, d2 = leg.legder(c, 1), leg.legder(c, 2)
    inner = inner - leg.legval(inner, d1) / leg.legval(inner, d2)
    pts = np.concatenate([[-1.0], np.sort(inner), [1.0]])
    pts.setflags(write=False)
    return pts


@lru_cache(maxsize=32)
def _coefficients(n: int) -> tuple[np.ndarray, np.ndarray]:
    # Lagrange basis on the GLL points in Legendre coefficients, and its derivative.
    inv = np.linalg.inv(leg.legvander(gll_points(n), n - 1))
    dinv = np.vstack([leg.legder(inv, axis=0), np.zeros((1, n))])
    return inv, dinv


def _legendre(r: np.ndarray, n: int) -> np.ndarray:
    # P_0..P_{n-1} at r, stacked on a last axis (contiguous, for a fast matmul).
    cols = [np.ones_like(r), r]
    for k in range(2, n):
        cols.append(((2 * k - 1) * r * cols[-1] - (k - 1) * cols[-2]) / k)
    return np.stack(cols[:n], axis=-1)


def lagrange(r: np.ndarray, n: int, deriv: bool = False) -> np.ndarray | tuple[np.ndarray, ...]:
    """Values ``L[..., i]`` of the ``n`` GLL Lagrange polynomials at ``r`` (and their
    derivatives when ``deriv``)."""
    r = np.asarray(r, dtype=np.float64)
    inv, dinv = _coefficients(n)
    vander = _legendre(r, n)
    if deriv:
        return vander @ inv, vander @ dinv
    return vander @ inv
