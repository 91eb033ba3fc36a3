"""The space-time sampler against analytic fields, at edges, the last frame and outside."""

from __future__ import annotations

import numpy as np
import pytest

from uavflow.errors import UavflowError
from uavflow.flow import FlowField, make_flow_dataset


def linear_flow(nt: int = 5, periodic: bool = False) -> FlowField:
    """u = 1 + 2x - 3y + 0.5t, v = -x + 4y - t on a grid that does not start at 0."""
    x = np.linspace(-1.0, 2.0, 13)
    y = np.linspace(0.5, 2.0, 7)
    t = 0.1 + 0.25 * np.arange(nt)
    T, Y, X = np.meshgrid(t, y, x, indexing="ij")
    u = 1 + 2 * X - 3 * Y + 0.5 * T
    v = -X + 4 * Y - T
    return FlowField.from_dataset(make_flow_dataset(
        x, y, t, u, v, title="linear", source="test", periodic_x=periodic))


def exact(x, y, t):
    return 1 + 2 * x - 3 * y + 0.5 * t, -x + 4 * y - t


def test_linear_fields_and_gradients_are_exact_everywhere_inside():
    flow = linear_flow()
    s = flow.sampler()
    rng = np.random.default_rng(1)
    n = 2000
    x = rng.uniform(-1.0, 2.0, n)
    y = rng.uniform(0.5, 2.0, n)
    t = rng.uniform(0.1, 1.1, n)
    u, v, ux, uy, vx, vy = s.velocity_and_gradients(x, y, t)
    ue, ve = exact(x, y, t)
    # float32 storage limits agreement to ~1e-6 relative.
    np.testing.assert_allclose(u, ue, atol=2e-5)
    np.testing.assert_allclose(v, ve, atol=2e-5)
    np.testing.assert_allclose(ux, 2.0, atol=5e-5)
    np.testing.assert_allclose(uy, -3.0, atol=5e-5)
    np.testing.assert_allclose(vx, -1.0, atol=5e-5)
    np.testing.assert_allclose(vy, 4.0, atol=5e-5)
    u2, v2 = s.velocity(x, y, t)
    np.testing.assert_array_equal(u2, u)
    np.testing.assert_array_equal(v2, v)


def test_grid_nodes_cell_edges_and_last_frame_return_stored_values():
    flow = linear_flow()
    s = flow.sampler()
    T, Y, X = np.meshgrid(np.arange(flow.nt), np.arange(flow.y.size), np.arange(flow.x.size),
                          indexing="ij")
    u, v = s.velocity(flow.x[X], flow.y[Y], flow.time[T])
    np.testing.assert_allclose(u, flow.u, rtol=0, atol=1e-6)
    np.testing.assert_allclose(v, flow.v, rtol=0, atol=1e-6)
    # The far corner at the last frame is in the last cell with fraction 1.
    u, v = s.velocity(np.array([2.0]), np.array([2.0]), np.array([flow.time[-1]]))
    assert u[0] == pytest.approx(flow.u[-1, -1, -1], abs=1e-6)
    assert v[0] == pytest.approx(flow.v[-1, -1, -1], abs=1e-6)


def test_outside_the_domain_clamps_values_and_zeroes_the_normal_gradient():
    flow = linear_flow()
    s = flow.sampler()
    x = np.array([-5.0, 3.0, 0.5, 0.5])
    y = np.array([1.0, 1.0, -1.0, 9.0])
    u, v, ux, uy, vx, vy = s.velocity_and_gradients(x, y, np.full(4, 0.6))
    ue, ve = exact(np.clip(x, -1, 2), np.clip(y, 0.5, 2), 0.6)
    np.testing.assert_allclose(u, ue, atol=2e-5)
    np.testing.assert_allclose(v, ve, atol=2e-5)
    np.testing.assert_allclose(ux[:2], 0.0)  # outside in x: no x-derivative
    np.testing.assert_allclose(uy[:2], -3.0, atol=5e-5)
    np.testing.assert_allclose(uy[2:], 0.0)  # outside in y: no y-derivative
    np.testing.assert_array_equal(s.inside(x, y), [False, False, False, False])
    assert s.inside(np.array([2.0]), np.array([0.5]))[0]


def test_time_outside_the_record_clamps_or_wraps():
    flow = linear_flow()
    clamp = flow.sampler("clamp")
    u_before, _ = clamp.velocity(np.array([0.0]), np.array([1.0]), np.array([-3.0]))
    u_first, _ = clamp.velocity(np.array([0.0]), np.array([1.0]), np.array([flow.time[0]]))
    assert u_before[0] == u_first[0]
    wrap = flow.sampler("wrap")
    period = flow.nt * flow.dt
    t = np.array([0.3, 0.3 + period, 0.3 - 2 * period])
    u, _ = wrap.velocity(np.zeros(3), np.ones(3), t)
    np.testing.assert_allclose(u, u[0], atol=1e-6)
    # Between the last and the first frame the record is blended linearly.
    t_mid = flow.time[-1] + 0.5 * flow.dt
    u_mid, _ = wrap.velocity(np.array([0.0]), np.array([1.0]), np.array([t_mid]))
    assert u_mid[0] == pytest.approx(0.5 * (flow.u[0, 2, 4] + flow.u[-1, 2, 4]), abs=1e-6)
    with pytest.raises(UavflowError, match="time_mode"):
        flow.sampler("bounce")


def test_single_frame_is_frozen():
    flow = linear_flow(nt=1)
    s = flow.sampler()
    u1, _ = s.velocity(np.array([0.3]), np.array([1.1]), np.array([0.0]))
    u2, _ = s.velocity(np.array([0.3]), np.array([1.1]), np.array([99.0]))
    assert u1[0] == u2[0] == pytest.approx(exact(0.3, 1.1, 0.1)[0], abs=2e-5)


def test_periodic_axis_wraps_through_the_seam():
    nx = 16
    L = 2 * np.pi
    x = np.arange(nx) * L / nx
    y = np.linspace(0.0, 1.0, 3)
    t = np.array([0.0])
    u = np.broadcast_to(np.sin(x), (1, 3, nx))
    flow = FlowField.from_dataset(make_flow_dataset(
        x, y, t, u, np.zeros_like(u), title="p", source="test", periodic_x=True))
    s = flow.sampler()
    # Halfway between the last node and the first one (through the seam).
    xq = np.array([x[-1] + 0.5 * L / nx, x[-1] + 0.5 * L / nx + L, -0.5 * L / nx])
    uq, _ = s.velocity(xq, np.full(3, 0.5), np.zeros(3))
    np.testing.assert_allclose(uq, 0.5 * (np.sin(x[-1]) + np.sin(x[0])), atol=1e-6)
    assert s.inside(np.array([100.0]), np.array([0.5]))[0]
