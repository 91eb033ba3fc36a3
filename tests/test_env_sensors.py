"""Range finders: analytic ray casting against rectangles, circles and the ground."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavflow.envs.sensors import (
    AHEAD,
    RAY_ANGLES,
    SNAP,
    cast_ray,
    inside_shape,
    range_finders,
    ray_circle,
    ray_rect,
)

BOX = (0.0, 1.0, 0.0, 1.0)
R2 = 1 / math.sqrt(2)


@pytest.mark.parametrize(
    ("origin", "direction", "expected"),
    [
        ((-1.0, 0.5), (1.0, 0.0), 1.0),  # left face
        ((2.5, 0.5), (-1.0, 0.0), 1.5),  # right face
        ((0.5, -1.0), (0.0, 1.0), 1.0),  # bottom face
        ((0.5, 3.0), (0.0, -1.0), 2.0),  # top face
    ],
)
def test_hits_every_face(origin, direction, expected):
    assert ray_rect(*origin, *direction, *BOX) == expected


def test_oblique_hits():
    s = ray_rect(-1.0, -0.5, R2, R2, *BOX)  # reaches x = 0 at y = 0.5: the left face
    assert s == pytest.approx(math.sqrt(2))
    s = ray_rect(0.5, -1.0, 0.6, 0.8, *BOX)  # reaches y = 0 at x = 1.25: beyond; misses
    assert s == math.inf
    s = ray_rect(0.25, -1.0, 0.6, 0.8, *BOX)  # reaches y = 0 at x = 1.0: the corner
    assert s == pytest.approx(1.25)
    s = ray_rect(-1.0, 0.25, R2, R2, *BOX)  # reaches x = 0 at y = 1.25: passes above
    assert s == math.inf


def test_parallel_rays():
    assert ray_rect(-1.0, 1.5, 1.0, 0.0, *BOX) == math.inf  # above, parallel to the top
    assert ray_rect(-1.0, -0.5, 1.0, 0.0, *BOX) == math.inf  # below
    assert ray_rect(0.5, 2.0, 0.0, 1.0, *BOX) == math.inf  # pointing away, parallel to sides
    assert ray_rect(-1.0, 1.0, 1.0, 0.0, *BOX) == 1.0  # grazing the top face counts
    assert ray_rect(1.0, -2.0, 0.0, 1.0, *BOX) == 2.0  # grazing the right face


def test_ray_from_a_point_on_the_surface():
    assert ray_rect(0.0, 0.5, -1.0, 0.0, *BOX) == math.inf  # leaving the left face
    assert ray_rect(0.0, 0.5, 1.0, 0.0, *BOX) == 0.0  # into the building
    assert ray_rect(0.0, 0.5, 0.0, 1.0, *BOX) == 0.0  # along the face
    assert ray_rect(0.5, 1.0, 0.0, 1.0, *BOX) == math.inf  # leaving the top face
    assert ray_rect(0.5, 0.5, 0.6, 0.8, *BOX) == 0.0  # from inside
    assert ray_circle(1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0) == math.inf  # leaving a circle
    assert ray_circle(1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0) == 0.0  # into it


def test_corners():
    assert ray_rect(-1.0, -1.0, R2, R2, *BOX) == pytest.approx(math.sqrt(2))  # (0, 0)
    assert ray_rect(2.0, 2.0, -R2, -R2, *BOX) == pytest.approx(math.sqrt(2))  # (1, 1)
    assert ray_rect(-1.0, 2.0, R2, -R2, *BOX) == pytest.approx(math.sqrt(2))  # (0, 1)
    assert ray_rect(1.0, 1.0, R2, R2, *BOX) == math.inf  # leaving from the corner
    # Aimed just inside / just outside the corner (1, 0) from (-1, -1).
    for aim, hit in ((0.999, True), (1.001, False)):
        dx, dy = aim + 1.0, 1.0
        n = math.hypot(dx, dy)
        assert (ray_rect(-1.0, -1.0, dx / n, dy / n, *BOX) < math.inf) == hit


def test_circles_and_tangents():
    assert ray_circle(-3.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0) == 2.0
    assert ray_circle(-3.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0) == 3.0  # tangent at (0, 1)
    assert ray_circle(-3.0, 1.5, 1.0, 0.0, 0.0, 0.0, 1.0) == math.inf
    assert ray_circle(3.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0) == math.inf  # behind
    assert ray_circle(0.2, 0.1, 0.0, 1.0, 0.0, 0.0, 1.0) == 0.0  # inside


def test_fan_rays_along_a_face_from_axis_aligned_headings():
    # cos(-pi/2) is 6e-17, not 0: the fan must still treat the ray as parallel to x = 1.
    d = range_finders([1.0], [2.0], [-math.pi / 2], np.array([BOX]), max_dist=4.0)[0]
    assert d[AHEAD] == 1.0
    d = range_finders([-1.0], [1.0], [0.0], np.array([BOX]), max_dist=4.0)[0]
    assert d[AHEAD] == 1.0  # along the top face y = 1


def test_fan_nothing_in_range_and_ground():
    rects = np.array([BOX])
    d = range_finders([10.0], [10.0], [0.3], rects, max_dist=2.0)
    assert d.shape == (1, 9) and np.all(d == 2.0)
    d = range_finders([10.0], [1.0], [-math.pi / 2], rects, max_dist=2.0, y_ground=0.0)
    assert d[0, AHEAD] == pytest.approx(1.0)
    assert np.all(d[0] <= 2.0)
    up = range_finders([10.0], [1.0], [math.pi / 2], rects, max_dist=2.0, y_ground=0.0)
    assert up[0, AHEAD] == 2.0


def test_fan_angles_and_paper_building():
    assert RAY_ANGLES.size == 9 and RAY_ANGLES[AHEAD] == 0.0
    np.testing.assert_allclose(np.diff(RAY_ANGLES), 2 * np.pi / 9)
    rects = np.array([[-0.25, 0.25, 0.0, 1.0], [1.25, 1.75, 0.0, 0.5]])
    d = range_finders([-0.5], [0.5], [0.0], rects, max_dist=2.0)[0]
    assert d[AHEAD] == pytest.approx(0.25)
    # k = +-1 at +-40 degrees also hit building 1's left face; the rays behind see nothing.
    assert d[AHEAD - 1] == d[AHEAD + 1] == pytest.approx(0.25 / math.cos(2 * math.pi / 9))
    assert np.all(d[[0, 1, 7, 8]] == 2.0)


finite = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(ox=finite, oy=finite, angle=st.floats(-4.0, 4.0), pick=st.integers(0, 3))
def test_hit_points_lie_on_the_shape_and_the_way_there_is_clear(ox, oy, angle, pick):
    # Axis-aligned directions are drawn often, where parallel-ray handling matters.
    if pick:
        angle = (pick - 1) * math.pi / 2 * (1 if angle > 0 else -1)
    dx, dy = math.cos(angle), math.sin(angle)
    if pick:
        dx, dy = round(dx), round(dy)
    dx, dy = (0.0 if abs(dx) < SNAP else dx), (0.0 if abs(dy) < SNAP else dy)  # as cast
    rects = np.array([BOX, [1.5, 2.0, -1.0, 0.5]])
    circles = np.array([[-1.5, 1.0, 0.5]])
    d = cast_ray(ox, oy, dx, dy, rects, circles, True, -2.5, 4.0)
    assert math.isfinite(d) and 0.0 <= d <= 4.0
    hx, hy = ox + d * dx, oy + d * dy
    start_inside = inside_shape(ox, oy, rects, circles) or oy <= -2.5
    if d < 4.0 and not start_inside:
        on = any(abs(hx - x0) < 1e-9 or abs(hx - x1) < 1e-9 or abs(hy - y0) < 1e-9
                 or abs(hy - y1) < 1e-9 for x0, x1, y0, y1 in rects
                 if x0 - 1e-9 <= hx <= x1 + 1e-9 and y0 - 1e-9 <= hy <= y1 + 1e-9)
        on |= abs(math.hypot(hx + 1.5, hy - 1.0) - 0.5) < 1e-9 or abs(hy + 2.5) < 1e-9
        assert on
    if not start_inside and d > 1e-9:  # (below that, the sample points round onto the hit)
        for f in np.linspace(0.0, 0.999, 25)[1:]:
            assert not inside_shape(ox + f * d * dx, oy + f * d * dy, rects, circles)
