"""The D3Q19 lattice-Boltzmann solver: known answers, conservation, reduction to the 2D solver."""

from __future__ import annotations

import numpy as np
import pytest

from uavflow.errors import ConfigError
from uavflow.flow.generate import build_solver, urban_config
from uavflow.flow.lbm import EDGE, FLUID
from uavflow.flow.lbm3d import CX, CY, CZ, MIRROR_Y, MIRROR_Z, OPP, D3Q19Channel, W, cell_kinds3d


def _extrude(a: np.ndarray, nz: int) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(a, (nz, *a.shape)))


def _duct_series(y: np.ndarray, z: np.ndarray, b: float, a: float, terms: int = 60) -> np.ndarray:
    """Fully developed laminar flow in a rectangular duct, y in [0, b], z in [-a/2, a/2]
    (White, Viscous Fluid Flow, eq. 3-48), up to a constant factor."""
    u = np.zeros(np.broadcast(y, z).shape)
    for n in range(1, 2 * terms, 2):
        u += ((1 - np.cosh(n * np.pi * z / b) / np.cosh(n * np.pi * a / (2 * b)))
              * np.sin(n * np.pi * y / b) / n**3)
    return u


def test_lattice_tables_are_d3q19() -> None:
    c = np.array([CX, CY, CZ])
    w = np.array(W)
    assert c.shape == (3, 19) and w.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(c @ w, 0.0, atol=1e-15)
    np.testing.assert_allclose((c * w) @ c.T, np.eye(3) / 3, atol=1e-15)  # isotropy, c_s^2 = 1/3
    assert all(np.array_equal(c[:, OPP[q]], -c[:, q]) for q in range(19))
    assert all(c[1, MIRROR_Y[q]] == -c[1, q] and c[2, MIRROR_Z[q]] == -c[2, q] for q in range(19))


def test_square_duct_matches_the_series_solution() -> None:
    # A 10 x 10 duct: ground and a no-slip top in y, solid planes in z (half-way walls);
    # uniform inflow, Re = U H / nu = 2, developed well before the middle section.
    nx, h = 40, 10
    solid = np.zeros((h + 2, h, nx), bool)
    solid[0] = solid[-1] = True
    u = 0.02
    s = D3Q19Channel(solid, 0.8, (np.full(h, u), np.zeros(h)), top="no-slip")
    s.initialise(np.full(s.shape, u), 0.0, 0.0)
    s.step(1500)
    _, ux, _, uz = s.moments()
    prof = ux[1:-1, :, nx // 2]
    c = np.arange(h) + 0.5
    ref = _duct_series(c[None, :], c[:, None] - h / 2, h, h)
    # Measured 0.8 % at the corners (bounce-back's wall position depends on tau).
    assert np.abs(prof / prof.mean() - ref / ref.mean()).max() < 0.012
    assert np.abs(prof - prof.T).max() < 1e-6 * u  # the square's diagonal symmetry
    assert np.abs(uz[1:-1, :, nx // 2]).max() < 1e-3 * u


def test_plates_with_free_slip_sides_give_a_spanwise_uniform_poiseuille_profile() -> None:
    # Free-slip (specular) sides on a spanwise-uniform flow change nothing across z.
    nx, ny = 40, 10
    u = 0.02
    s = D3Q19Channel(np.zeros((4, ny, nx), bool), 0.8, (np.full(ny, u), np.zeros(ny)),
                     top="no-slip", sides="free-slip")
    s.initialise(np.full(s.shape, u), 0.0, 0.0)
    s.step(1500)
    _, ux, _, uz = s.moments()
    assert np.abs(ux - ux[:1]).max() == 0.0 and np.abs(uz).max() < 1e-16
    prof = ux[0, :, nx // 2]
    y = np.arange(ny) + 0.5
    ref = y * (ny - y)
    assert np.abs(prof / prof.mean() - ref / ref.mean()).max() < 0.005  # measured 0.2 %


@pytest.mark.parametrize("sides, top", [("periodic", "no-slip"), ("free-slip", "free-slip")])
def test_mass_is_conserved_in_a_closed_box(sides: str, top: str) -> None:
    nz, ny, nx = 8, 10, 12
    solid = np.zeros((nz, ny, nx), bool)
    solid[:, :, 0] = solid[:, :, -1] = True  # closes the inlet and the outlet
    solid[2:5, :4, 4:7] = True  # a building
    s = D3Q19Channel(solid, 0.55, (np.zeros(ny), np.zeros(ny)), smagorinsky=0.2, top=top,
                     sides=sides)
    rng = np.random.default_rng(0)
    s.initialise(*(0.02 * rng.standard_normal(s.shape) for _ in range(3)),
                 rho=1.0 + 0.01 * rng.standard_normal(s.shape))
    fluid = ~s.solid
    m0 = s.f[:, fluid].sum()
    s.step(200)
    assert np.isfinite(s.f).all()
    assert s.f[:, fluid].sum() == pytest.approx(m0, rel=1e-12)


def test_spanwise_uniform_run_matches_the_2d_solver() -> None:
    # The coarse urban set-up (power-law inflow, both buildings, Smagorinsky, sponge,
    # free-slip top) extruded over a periodic span of 3 cells.
    cfg = urban_config().with_(resolution=8, reynolds=200.0)
    s2, lat = build_solver(cfg, parallel=False)
    _, ux0, uy0 = s2.moments()
    nz = 3
    s3 = D3Q19Channel(_extrude(s2.solid, nz), _extrude(s2.tau0, nz), (s2.uin_x, s2.uin_y),
                      smagorinsky=cfg.smagorinsky, sponge=_extrude(s2.sponge, nz), top=cfg.top,
                      sides="periodic")
    s3.initialise(_extrude(ux0, nz), _extrude(uy0, nz), 0.0)
    for s in (s2, s3):
        s.step(20, ramp=0.5)
        s.step(180)
    _, ux2, uy2 = s2.moments()
    _, ux3, uy3, uz3 = s3.moments()
    assert np.abs(ux3 - ux3[:1]).max() == 0.0 and np.abs(uz3).max() < 1e-15
    du = np.abs(ux3[0] - ux2) / lat.u
    dv = np.abs(uy3[0] - uy2) / lat.u
    assert np.abs(uy2).max() / lat.u > 0.5  # a flow that moved, not a trivial one
    # The lattices differ only through the zz moment of the non-equilibrium part
    # (second order in the continuity error): measured max 0.6 % of U at the corner of
    # building 1's roof, mean 3e-4.
    assert max(du.max(), dv.max()) < 0.01
    assert max(du.mean(), dv.mean()) < 6e-4


def test_periodic_span_has_no_side_edges() -> None:
    solid = np.zeros((4, 5, 6), bool)
    assert (cell_kinds3d(solid, periodic=True)[:, 1:-1, 1:-1] == FLUID).all()
    assert (cell_kinds3d(solid, periodic=False)[[0, -1]] == EDGE).all()


def test_invalid_set_ups_are_config_errors() -> None:
    flat = (np.zeros(5), np.zeros(5))
    with pytest.raises(ConfigError, match="relaxation"):
        D3Q19Channel(np.zeros((5, 5, 5), bool), 0.5, flat)
    with pytest.raises(ConfigError, match="spanwise"):
        D3Q19Channel(np.zeros((5, 5, 5), bool), 0.6, flat, sides="open")
    with pytest.raises(ConfigError, match="3D"):
        D3Q19Channel(np.zeros((5, 5), bool), 0.6, flat)
