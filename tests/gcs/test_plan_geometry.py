"""Clearance geometry and clear routes, checked against dense sampling of the obstacles' own
surface distance (controller.obstacles.Obstacle.clearance) and closed-form shortest paths."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from controller.clearance import column_clear_height, polyline_clearance, segments_clearance
from controller.obstacles import Obstacle
from gcs.plan.route import SPOT_STEP_M, Airspace, clear_route, find_landing


def sampled_min(points: np.ndarray, ob: Obstacle, per_m: int = 2000) -> float:
    """Minimum clearance of a polyline by brute-force dense sampling (independent of the
    closest-point formula)."""
    out = math.inf
    for a, b in zip(points[:-1], points[1:], strict=True):
        n = max(2, int(np.linalg.norm(b - a) * per_m) + 2)
        s = np.linspace(0.0, 1.0, n)[:, None]
        out = min(out, float(np.min(ob.clearance(a + s * (b - a)))))
    return out


def space(obstacles, margin=0.3, lo=(-10, -10, -0.5), hi=(10, 10, 10), alt=10.0) -> Airspace:
    return Airspace(tuple(obstacles), margin, np.array(lo, float), np.array(hi, float), alt)


def test_segment_through_sphere_and_beside_cylinder():
    ball = Obstacle((0.0, 0.0, 0.0), 1.0, 1.5)
    r = segments_clearance(np.array([[-2.0, 0.5, 0.0]]), np.array([[2.0, 0.5, 0.0]]), ball)
    assert r.clearance[0] == pytest.approx(-0.5)
    np.testing.assert_allclose(r.point[0], [0.0, 0.5, 0.0], atol=1e-12)
    assert r.s[0] == pytest.approx(0.5)
    # a segment pointing away: the closest point is its start
    r = segments_clearance(np.array([[2.0, 0.0, 0.0]]), np.array([[5.0, 0.0, 0.0]]), ball)
    assert r.clearance[0] == pytest.approx(1.0) and r.s[0] == 0.0
    # a vertical pole ignores height: a tall vertical segment 2 m from the axis clears by 1 m
    pole = Obstacle((0.0, 0.0, 0.0), 1.0, 1.5, shape="cylinder")
    r = segments_clearance(np.array([[2.0, 0.0, -50.0]]), np.array([[2.0, 0.0, 80.0]]), pole)
    assert r.clearance[0] == pytest.approx(1.0)


coord = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    a=st.tuples(coord, coord, coord),
    b=st.tuples(coord, coord, coord),
    c=st.tuples(coord, coord, coord),
    r=st.floats(0.1, 1.5),
    shape=st.sampled_from(["sphere", "cylinder"]),
)
def test_segment_clearance_matches_dense_sampling(a, b, c, r, shape):
    ob = Obstacle(c, r, r, shape=shape)
    pts = np.array([a, b], dtype=float)
    exact = segments_clearance(pts[:1], pts[1:], ob)
    dense = sampled_min(pts, ob)
    # the exact minimum is below every sample, and the samples come within the sampling step
    assert exact.clearance[0] <= dense + 1e-9
    assert exact.clearance[0] >= dense - 1e-3
    # the reported closest point is on the segment and has that clearance
    assert float(ob.clearance(exact.point[0])) == pytest.approx(exact.clearance[0], abs=1e-9)


def test_polyline_clearance_time_is_interpolated():
    ob = Obstacle((1.0, 1.0, 0.0), 0.5, 0.5)
    pts = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 2.0, 0.0]])
    pc = polyline_clearance(pts, [0.0, 2.0, 4.0], ob)
    # two closest points at distance 1 (x = 1 on the first edge, y = 1 on the second): first
    assert pc.clearance == pytest.approx(0.5)
    assert pc.point == pytest.approx((1.0, 0.0, 0.0))
    assert pc.t == pytest.approx(1.0)


def test_column_clear_height_is_the_margin_boundary():
    ob = Obstacle((0.3, 0.0, 2.0), 0.5, 0.8)
    z = column_clear_height(0.0, 0.0, 5.0, ob, 0.3)
    assert z == pytest.approx(2.0 - math.sqrt(0.8**2 - 0.3**2))
    below = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, z - 1e-6]])
    above = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, z + 0.01]])
    assert sampled_min(below, ob) >= 0.3 - 1e-6
    assert sampled_min(above, ob) < 0.3
    # a pole over the column, and a sphere sitting on the ground over it: no free height
    assert column_clear_height(0, 0, 5, Obstacle((0.5, 0, 0), 0.4, 0.4, "cylinder"), 0.3) < 0
    assert column_clear_height(0, 0, 5, Obstacle((0, 0, 0.2), 0.4, 0.4), 0.3) < 0
    # far away: the whole column
    assert column_clear_height(0, 0, 5, Obstacle((3, 0, 1), 0.4, 0.4), 0.3) == 5.0


def test_route_around_a_pole_is_near_the_geodesic():
    pole = Obstacle((0.0, 0.0, 0.0), 0.5, 0.8, shape="cylinder")
    sp = space([pole], margin=0.3)
    a, b = np.array([-3.0, 0.0, 1.5]), np.array([3.0, 0.0, 1.5])
    wp = clear_route(a, b, sp)
    assert wp is not None
    np.testing.assert_allclose(wp[0], a)
    np.testing.assert_allclose(wp[-1], b)
    assert sampled_min(wp, pole) >= 0.3 - 1e-9
    length = float(np.sum(np.linalg.norm(np.diff(wp, axis=0), axis=1)))
    # shortest path around a disc of radius R between points d either side of it
    R, d = 0.8, 3.0
    geodesic = 2 * math.sqrt(d * d - R * R) + R * (math.pi - 2 * math.acos(R / d))
    assert geodesic - 1e-9 <= length <= 1.05 * geodesic


def test_route_over_a_sphere_when_the_sides_are_walled():
    # a sphere on the straight line, two poles closing the way around at that height
    ball = Obstacle((0.0, 0.0, 1.5), 0.5, 0.8)
    walls = [Obstacle((0.0, y, 0.0), 1.0, 1.0, shape="cylinder") for y in (-1.7, 1.7)]
    sp = space([ball, *walls], margin=0.3, lo=(-5, -1.2, -0.5), hi=(5, 1.2, 6))
    a, b = np.array([-3.0, 0.0, 1.5]), np.array([3.0, 0.0, 1.5])
    wp = clear_route(a, b, sp)
    assert wp is not None
    for ob in sp.obstacles:
        assert sampled_min(wp, ob) >= 0.3 - 1e-9
    assert np.max(wp[:, 2]) >= 1.5 + 0.8  # it climbs over the ball (top + margin)
    assert np.all(wp[:, 1] >= -1.2) and np.all(wp[:, 1] <= 1.2)


def test_no_route_through_a_closed_wall():
    wall = Obstacle((0.0, 0.0, 0.0), 1.0, 1.0, shape="cylinder")
    sp = space([wall], lo=(-5, -0.5, -0.5), hi=(5, 0.5, 5))
    assert clear_route([-3.0, 0.0, 1.0], [3.0, 0.0, 1.0], sp) is None


@settings(max_examples=25, deadline=None)
@given(
    centres=st.lists(st.tuples(coord, coord, st.floats(0.5, 3.0)), min_size=1, max_size=3),
    radii=st.lists(st.floats(0.2, 0.8), min_size=3, max_size=3),
    shapes=st.lists(st.sampled_from(["sphere", "cylinder"]), min_size=3, max_size=3),
    a=st.tuples(st.floats(-4, 4), st.floats(-4, 4), st.floats(0.6, 3)),
    b=st.tuples(st.floats(-4, 4), st.floats(-4, 4), st.floats(0.6, 3)),
)
def test_any_route_found_is_clear(centres, radii, shapes, a, b):
    obs = [
        Obstacle(c, r, r, shape=s) for c, r, s in zip(centres, radii, shapes, strict=False)
    ]
    sp = space(obs, margin=0.3)
    a, b = np.array(a), np.array(b)
    # an end inside the margin is a different contract (tested elsewhere)
    assume(min(sp.clearance(a), sp.clearance(b)) >= 0.3)
    wp = clear_route(a, b, sp)
    if wp is None:
        return
    np.testing.assert_allclose(wp[0], a)
    np.testing.assert_allclose(wp[-1], b)
    for ob in obs:
        assert sampled_min(wp, ob, per_m=400) >= 0.3 - 1e-3
    assert np.all(wp[1:-1, 2] <= sp.ceiling - 0.3 + 1e-9)


def test_route_out_of_the_margin_never_gets_closer():
    ball = Obstacle((0.0, 0.0, 1.5), 0.5, 0.8)
    sp = space([ball], margin=0.3)
    start = np.array([0.0, 0.0, 2.1])  # 0.1 m above the top: inside the margin
    wp = clear_route(start, [3.0, 0.0, 2.1], sp)
    assert wp is not None
    assert sampled_min(wp, ball) >= 0.1 - 1e-9


def test_nearest_free_landing_spot_beside_a_sphere():
    ball = Obstacle((-3.0, 0.0, 0.6), 0.5, 0.8)
    sp = space([ball], margin=0.3)
    start = np.array([-3.0, 0.0, 3.25])
    route = find_landing(start, sp)
    assert route is not None and route.moved
    spot = np.array(route.spot)
    reach = 0.5 + 0.3
    # nearest: the column must be >= radius + margin from the centre, and no farther than
    # the next ring of the search
    d = float(np.hypot(*(spot - [-3.0, 0.0])))
    assert reach - 1e-9 <= d <= reach + SPOT_STEP_M + 1e-9
    assert route.waypoints[-1][2] == 0.0
    np.testing.assert_allclose(route.waypoints[-1][:2], spot)
    assert sampled_min(route.waypoints, ball) >= 0.3 - 1e-9


def test_straight_landing_when_clear_and_named_spot():
    ball = Obstacle((-3.0, 0.0, 0.6), 0.5, 0.8)
    sp = space([ball], margin=0.3)
    r = find_landing([0.0, 0.0, 2.0], sp)
    assert r is not None and not r.moved
    np.testing.assert_allclose(r.waypoints, [[0, 0, 2], [0, 0, 0]])
    # a named spot under the ball: none; a clear named spot: reached at the start's altitude
    assert find_landing([-3.0, 0.0, 3.0], sp, land_at=[-3.0, 0.2]) is None
    r = find_landing([-3.0, 0.0, 3.0], sp, land_at=[1.0, 1.0])
    assert r is not None and r.spot == (1.0, 1.0)
    assert r.waypoints[-2][2] == pytest.approx(3.0)
    assert sampled_min(r.waypoints, ball) >= 0.3


def test_no_landing_spot_in_a_tight_fence_or_inside_a_pole():
    # every spot the fence (shrunk by the margin) leaves is within radius + margin of the ball
    ball = Obstacle((0.0, 0.0, 0.6), 0.5, 0.8)
    sp = space([ball], margin=0.3, lo=(-0.8, -0.8, -0.5), hi=(0.8, 0.8, 5))
    assert find_landing([0.0, 0.0, 2.0], sp) is None
    # wider (corners 0.65 * sqrt(2) = 0.92 m > 0.8 m from the centre): a spot exists
    sp = space([ball], margin=0.3, lo=(-0.95, -0.95, -0.5), hi=(0.95, 0.95, 5))
    r = find_landing([0.0, 0.0, 2.0], sp)
    assert r is not None and sampled_min(r.waypoints, ball) >= 0.3 - 1e-9
    # a vehicle somehow inside a pole covering the fence: no touchdown point keeps the margin
    pole = Obstacle((0.0, 0.0, 0.0), 3.0, 3.0, shape="cylinder")
    sp = space([pole], margin=0.3, lo=(-2, -2, -0.5), hi=(2, 2, 5))
    assert find_landing([0.0, 0.0, 2.0], sp) is None
