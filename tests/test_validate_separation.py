"""The separation/reattachment measurement of benchmarks/validate_separation.py, on synthetic
near-wall fields whose sign changes are known (no simulation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.bench_helpers import load_benchmark


def _module():
    return load_benchmark("validate_separation")


vs = _module()


def test_crossings_interpolate_linearly_and_keep_direction() -> None:
    x = np.arange(10) * 0.5
    u = x - 1.3  # one rising zero at 1.3, exact for linear interpolation
    assert vs.crossings(u, x, rising=True) == pytest.approx([1.3])
    assert vs.crossings(u, x, rising=False) == []
    assert vs.crossings(-u, x, rising=False) == pytest.approx([1.3])


def _field(dy: float, x: np.ndarray) -> np.ndarray:
    """Three cell rows off each wall of a field with exact linear-quadratic near-wall
    profiles u = a(x) y + b y^2: bottom a = x - 6 (reattachment at 6), top a with zeros at 5
    (separation) and 10 (reattachment)."""
    ys = (np.arange(3) + 0.5) * dy
    a_low = x - 6.0
    a_top = (x - 5.0) * (x - 10.0) / 10.0
    b = 40.0  # a curvature that moves the first row's zero off the wall's
    low = a_low[None, :] * ys[:, None] + b * ys[:, None] ** 2
    top = a_top[None, :] * ys[:, None] + b * ys[:, None] ** 2
    return np.vstack([low, np.full((4, x.size), 1.0), top[::-1]])


def test_wall_shear_extrapolation_finds_the_wall_zeros_the_first_row_misses() -> None:
    x = np.linspace(0.0, 20.0, 801)
    ux = _field(0.05, x)
    wall = vs.positions(ux, x, "wall")
    assert wall["lower_reattachment"] == pytest.approx(6.0, abs=1e-3)
    assert wall["upper_separation"] == pytest.approx(5.0, abs=1e-3)
    assert wall["upper_reattachment"] == pytest.approx(10.0, abs=1e-3)
    row = vs.positions(ux, x, "row")
    # u1 = a dy/2 + b dy^2/4 = 0 one b dy / 2 = 1 upstream of the wall zero on the bottom
    assert row["lower_reattachment"] == pytest.approx(5.0, abs=1e-3)


def test_absent_bubble_is_nan_and_counts_as_settled() -> None:
    x = np.linspace(0.0, 20.0, 201)
    ux = np.vstack([np.broadcast_to(x - 7.0, (2, x.size)), np.ones((2, x.size))])
    pos = vs.positions(ux, x)
    assert pos["lower_reattachment"] == pytest.approx(7.0)
    assert math.isnan(pos["upper_separation"]) and math.isnan(pos["upper_reattachment"])
    assert vs.settled(pos, dict(pos), 1e-3)
    moved = {**pos, "lower_reattachment": 7.1}
    assert not vs.settled(pos, moved, 1e-3)
    appeared = {**pos, "upper_separation": 5.0}
    assert not vs.settled(pos, appeared, 1e-3)


def test_bounce_back_face_puts_x0_on_the_solid_face() -> None:
    solid, profile, xc, _ = vs.step_geometry(8, 2.0, "wall")
    assert solid[:4, 0].all() and not solid[4:, 0].any() and not solid[:, 1:].any()
    assert xc[1] == pytest.approx(0.5 / 8)  # first fluid column's centre, half a cell in
    assert profile[:4].sum() == 0.0 and profile[4:].mean() == pytest.approx(1.0, rel=0.04)


def test_block_reattachment_is_taken_after_the_rear_face() -> None:
    solid, profile, xc, yc = vs.block_geometry(4, 6.0, 4.0, upstream=2.0, width=1.0)
    assert solid[:4].any(axis=0).sum() == 4 and not solid[4:].any()
    assert -1.0 < xc[solid[0]].min() and xc[solid[0]].max() < 0.0  # rear face at x = 0
    assert profile.mean() == pytest.approx(1.0, rel=0.01)
    # a front bubble before the block (rising crossing at -2.5) is not the reattachment
    u = np.where(xc < 0.0, np.sign(xc + 2.5), xc - 3.2)
    ux = np.vstack([u, u, np.ones((len(yc) - 2, len(xc)))])
    assert vs.block_positions(ux, xc)["reattachment"] == pytest.approx(3.2, abs=1e-9)


def test_fence_geometry_and_its_upper_wall_bubble() -> None:
    """Carvalho's fence: 0.75 of the channel, one cell wide at least; the upper wall's bubble
    is its first separation after the rear face and the reattachment after that."""
    solid, profile, xc, yc = vs.block_geometry(8, 15.0, 4.0 / 3.0, upstream=8.0, width=0.133)
    assert solid.shape[0] == round(8 * 4 / 3) and solid.any(axis=1).sum() == 8
    assert solid.any(axis=0).sum() == 1 and xc[solid[0]].max() < 0.0 < xc[~solid[0]].max()
    assert profile.mean() == pytest.approx(1.0, rel=0.01)
    floor = xc - 4.4
    # a speck of reversed flow at x = 0.5-0.6 beside the bubble: the longer one is reported
    top = np.where(xc < 0.0, -1.0, np.where(((xc > 4.0) & (xc < 6.0))
                                             | ((xc > 0.5) & (xc < 0.6)), -1.0, 1.0))
    ux = np.vstack([floor, floor, np.ones((len(yc) - 4, len(xc))), top, top])
    p = vs.block_positions(ux, xc)
    assert p["reattachment"] == pytest.approx(4.4, abs=1e-9)
    assert 3.9 < p["upper_separation"] < 4.1 and 5.9 < p["upper_reattachment"] < 6.1
    ux[-2:] = 1.0  # no bubble on the upper wall
    assert math.isnan(vs.block_positions(ux, xc)["upper_separation"])


def test_warm_start_interpolation_is_exact_for_linear_fields() -> None:
    ys, xs = np.linspace(0.0, 1.0, 5), np.linspace(0.0, 4.0, 9)
    field = 2.0 * ys[:, None] + 0.5 * xs[None, :]
    yd, xd = np.linspace(0.1, 0.9, 7), np.linspace(0.3, 3.7, 11)
    got = vs._interp2(field, (ys, xs), (yd, xd))
    assert np.allclose(got, 2.0 * yd[:, None] + 0.5 * xd[None, :])


def test_flux_reynolds_scales_with_the_carried_flux_and_ignores_solid_cells() -> None:
    solid = np.zeros((8, 6), bool)
    solid[:4, 2] = True  # a block column: its open cells carry the whole flux
    ux = np.full((8, 6), 0.05)
    ux[4:, 2] = 0.1
    ux[:4, 2] = 7.0  # whatever a solid cell holds
    nominal = 0.05 * 8
    assert vs.flux_reynolds(ux, solid, 800.0, nominal) == pytest.approx(800.0)
    assert vs.flux_reynolds(1.01 * ux, solid, 800.0, nominal) == pytest.approx(808.0)
