"""Tests of controller.trajectories against calculus, geometry and kinematics.

Derivatives are checked against 4th-order central finite differences of the values, geometry
against closed-form curves, and the body-frame reference velocity against what a vehicle
flying the path with that heading must see.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from controller.model import rotation
from controller.trajectories import (
    Circle,
    FigureEight,
    Helix,
    Hover,
    Line,
    Trajectory,
    Waypoints,
    YawFixed,
    YawLookAt,
    YawTangent,
    make_trajectory,
    make_yaw,
)

H = 1e-3  # finite-difference step (s)
SQUARE = [[0, 0, 1], [5, 0, 1], [5, 5, 2], [0, 5, 1], [0, 0, 1]]


def fd(f, ts: np.ndarray, h: float = H) -> np.ndarray:
    """4th-order central difference d/dt of f (ts -> (n, k) array) at ts."""
    return (-f(ts + 2 * h) + 8 * f(ts + h) - 8 * f(ts - h) + f(ts - 2 * h)) / (12 * h)


def paths() -> dict[str, object]:
    return {
        "hover": Hover([1.0, -2.0, 3.0]),
        "line": Line([0, 0, 1], [4, 3, 2], max_speed=1.5),
        "line_vertical": Line([1, 1, 0], [1, 1, 5], duration=6.0),
        "circle": Circle([1, 2, 3], radius=3.0, period=10.0, phase=0.4),
        "circle_cw": Circle([0, 0, 2], radius=2.0, period=8.0, clockwise=True),
        "figure_eight": FigureEight([0, 0, 2], radius=4.0, period=20.0, phase=0.3),
        "helix": Helix([0, 0, 1], radius=2.0, period=12.0, climb_rate=0.2),
        "waypoints": Waypoints(SQUARE, max_speed=2.0, max_accel=1.5),
        "waypoints_min_snap": Waypoints(SQUARE, max_speed=2.0, spline="min_snap"),
    }


PATHS = paths()
YAWS = {
    "fixed": YawFixed(0.7),
    "tangent": YawTangent(),
    "look_at": YawLookAt([2.5, 7.0, 0.0]),
}


def _avoid(tr: Trajectory) -> list[float]:
    """Times where the reference is only C^2 by construction (ends, yaw bridge joints)."""
    times = [0.0]
    if tr.duration is not None and tr.period is None:
        times.append(tr.duration)
    times += list(getattr(tr.path, "knot_times", []))  # spline knots: C^3, snap jumps
    track = getattr(tr._yaw, "track", None)
    if track is not None and not track.constant:
        for ta, tb, _ in track.bridges:
            for k in range(-6, 7):
                shift = k * track.length if track.periodic else 0.0
                times += [ta + shift, tb + shift]
    return times


def _times_for(tr_or_path, fractions: list[float]) -> np.ndarray:
    span = tr_or_path.duration if tr_or_path.duration else 10.0
    return np.array([-0.5 * span + 2.5 * span * f for f in fractions])


# ----------------------------------------------------------------------------- derivatives


@pytest.mark.parametrize("name", list(PATHS))
@settings(max_examples=15, deadline=None)
@given(fractions=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=8))
def test_path_derivatives_match_finite_differences(name, fractions):
    path = PATHS[name]
    ts = _times_for(path, fractions)
    ends = [0.0] + ([path.duration] if path.duration and path.period is None else [])
    # the stencil must not straddle a knot: the spline is C^3 there, its snap jumps, so the
    # finite difference of the acceleration is off by ~H * jump (not the code's error)
    ends += list(getattr(path, "knot_times", []))
    ts = ts[[min(abs(t - e) for e in ends) > 5 * H for t in ts]]
    assume(ts.size > 0)
    s = path.evaluate(ts)
    for value, deriv in (("p", "v"), ("v", "a"), ("a", "j")):
        num = fd(lambda t, value=value: getattr(path.evaluate(t), value), ts)
        exact = getattr(s, deriv)
        scale = 1.0 + np.max(np.abs(exact))
        np.testing.assert_allclose(exact, num, atol=1e-6 * scale, err_msg=f"{name} {deriv}")


COMBOS = [(p, y) for p in PATHS for y in YAWS]
TRAJ = {(p, y): Trajectory(PATHS[p], YAWS[y]) for p, y in COMBOS}


@pytest.mark.parametrize(("path_name", "yaw_name"), COMBOS)
@settings(max_examples=10, deadline=None)
@given(fractions=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=8))
def test_reference_derivatives_match_finite_differences(path_name, yaw_name, fractions):
    tr = TRAJ[(path_name, yaw_name)]
    ts = _times_for(tr, fractions)
    avoid = _avoid(tr)
    ts = ts[[min(abs(t - a) for a in avoid) > 5 * H for t in ts]]
    assume(ts.size > 0)
    b = tr.sample_many(ts)
    d_eta = fd(lambda t: tr.sample_many(t).eta, ts)
    d_eta_dot = fd(lambda t: tr.sample_many(t).eta_dot, ts)
    np.testing.assert_allclose(b.eta_dot, d_eta, atol=1e-6 * (1 + np.max(np.abs(b.eta_dot))))
    np.testing.assert_allclose(b.eta_ddot, d_eta_dot, atol=1e-5 * (1 + np.max(np.abs(b.eta_ddot))))


def test_single_samples_equal_batch():
    for (p, y), tr in TRAJ.items():
        ts = np.array([-3.0, 0.0, 0.37, 5.5, 13.0, 41.0, 123.4])
        b = tr.sample_many(ts)
        for i, t in enumerate(ts):
            s = tr.sample(float(t))
            np.testing.assert_allclose(s.eta, b.eta[i], atol=1e-12, err_msg=f"{p}/{y}")
            np.testing.assert_allclose(s.eta_dot, b.eta_dot[i], atol=1e-12)
            np.testing.assert_allclose(s.eta_ddot, b.eta_ddot[i], atol=1e-12)


# ----------------------------------------------------------------------------- yaw continuity


@pytest.mark.parametrize("clockwise", [False, True])
def test_tangent_yaw_on_circle_unwraps_over_five_laps(clockwise):
    period, radius = 8.0, 2.0
    tr = Trajectory(Circle([0, 0, 1], radius, period, clockwise=clockwise), YawTangent())
    ts = np.linspace(0.0, 5 * period, 20001)
    psi = tr.sample_many(ts).eta[:, 3]
    step_bound = 2 * math.pi / period * (ts[1] - ts[0]) * (1 + 1e-9)
    assert np.max(np.abs(np.diff(psi))) <= step_bound
    sign = -1.0 if clockwise else 1.0
    for t in (0.0, 1.3, 7.9):
        diff = tr.sample(t + 5 * period).eta[3] - tr.sample(t).eta[3]
        assert diff == pytest.approx(sign * 5 * 2 * math.pi, abs=1e-9)


@pytest.mark.parametrize(
    ("path_name", "yaw", "laps_winding"),
    [
        ("figure_eight", YawTangent(), 0.0),  # a figure eight has turning number 0
        ("circle", YawLookAt([1.0, 2.0]), 2 * math.pi),  # looking at the centre
        ("figure_eight", YawLookAt([0.0, 0.0]), 0.0),  # passes through the point: bridged
        ("helix", YawLookAt([0.0, 0.0]), 2 * math.pi),
    ],
)
def test_tracked_yaw_is_continuous_and_winds_per_lap(path_name, yaw, laps_winding):
    path = PATHS[path_name]
    tr = Trajectory(path, yaw)
    period = path.period
    ts = np.linspace(-period, 5 * period, 60001)
    b = tr.sample_many(ts)
    dt = ts[1] - ts[0]
    # Continuous: every step explained by the (bounded) yaw rate.
    assert (
        np.max(np.abs(np.diff(b.eta[:, 3]))) <= np.max(np.abs(b.eta_dot[:, 3])) * dt * 1.01 + 1e-9
    )
    # C^2: the rate changes only by what the yaw acceleration allows.
    assert (
        np.max(np.abs(np.diff(b.eta_dot[:, 3])))
        <= np.max(np.abs(b.eta_ddot[:, 3])) * dt * 1.01 + 1e-9
    )
    for t in (0.0, 2.2, 0.7 * period):
        diff = tr.sample(t + 5 * period).eta[3] - tr.sample(t).eta[3]
        assert diff == pytest.approx(5 * laps_winding, abs=1e-9)


def test_tangent_yaw_waypoints_at_rest_at_both_ends_and_continuous():
    path = PATHS["waypoints"]
    tr = Trajectory(path, YawTangent())
    T = path.duration
    ts = np.linspace(-1.0, T + 1.0, 100001)
    b = tr.sample_many(ts)
    dt = ts[1] - ts[0]
    assert (
        np.max(np.abs(np.diff(b.eta[:, 3]))) <= np.max(np.abs(b.eta_dot[:, 3])) * dt * 1.01 + 1e-9
    )
    assert (
        np.max(np.abs(np.diff(b.eta_dot[:, 3])))
        <= np.max(np.abs(b.eta_ddot[:, 3])) * dt * 1.01 + 1e-9
    )
    for t in (-1.0, 0.0, T, T + 1.0):
        s = tr.sample(t)
        assert s.eta_dot[3] == pytest.approx(0.0, abs=1e-9)
        assert s.eta_ddot[3] == pytest.approx(0.0, abs=1e-9)
    # First leg goes east, last leg comes back south (from (0,5) to (0,0)): heading at the
    # start ~ 0 and at the end ~ -pi/2 modulo 2 pi (it turned left 3 times: +3 pi/2).
    assert math.remainder(tr.sample(0.0).eta[3], 2 * math.pi) == pytest.approx(0.0, abs=0.15)
    assert tr.sample(T).eta[3] == pytest.approx(1.5 * math.pi, abs=0.15)


@pytest.mark.parametrize(
    ("path_name", "yaw"),
    [
        ("waypoints", YawTangent()),
        ("waypoints_min_snap", YawTangent(min_speed=0.5)),
        ("figure_eight", YawLookAt([0.0, 0.0], min_distance=0.5)),
        ("line", YawLookAt([2.0, 1.5], min_distance=0.5)),  # flies through the point
        ("climb_stop", YawTangent(min_speed=0.3)),  # heading 3pi/2 before a climb, ~0 after
    ],
)
def test_yaw_is_c2_where_undefined_heading_is_bridged(path_name, yaw):
    """Bridges turn the short way; left/right limits of psi, psi', psi'' agree at the joints."""
    path = PATHS.get(path_name) or Waypoints(
        SQUARE[:-1] + [[0, 0, 1], [0, 0, 3], [3, -0.5, 3]], 1.0
    )
    tr = Trajectory(path, yaw)
    track = tr._yaw.track
    assert track.bridges, "this case is meant to exercise a bridge"
    eps = 1e-7
    for ta, tb, _ in track.bridges:
        turn = tr.sample(tb).eta[3] - tr.sample(ta).eta[3]
        assert abs(turn) <= math.pi + 1e-9  # the short way round
        for t in (ta, tb):
            b = tr.sample_many(np.array([t - eps, t + eps]))
            scale = 1.0 + np.abs(b.eta_ddot[:, 3]).max()
            assert abs(b.eta[1, 3] - b.eta[0, 3]) < 1e-5
            assert abs(b.eta_dot[1, 3] - b.eta_dot[0, 3]) < 1e-5 * scale
            assert abs(b.eta_ddot[1, 3] - b.eta_ddot[0, 3]) < 1e-4 * scale


def test_tangent_yaw_where_heading_undefined_uses_line_direction_or_fallback():
    line = Trajectory(Line([0, 0, 1], [3, 3, 1], duration=5.0), YawTangent())
    for t in (-1.0, 0.0, 2.0, 5.0, 9.0):
        s = line.sample(t)
        assert s.eta[3] == pytest.approx(math.pi / 4)
        assert s.eta_dot[3] == 0.0 and s.eta_ddot[3] == 0.0
    for path in (Hover([0, 0, 2]), Line([0, 0, 0], [0, 0, 4], duration=4.0)):
        for fallback, expected in ((None, 0.0), (1.2, 1.2)):
            tr = Trajectory(path, YawTangent(fallback=fallback))
            b = tr.sample_many(np.array([-1.0, 0.0, 1.5, 100.0]))
            np.testing.assert_allclose(b.eta[:, 3], expected)
            np.testing.assert_allclose(b.eta_dot[:, 3], 0.0)


# ----------------------------------------------------------------------------- kinematics


@pytest.mark.parametrize("clockwise", [False, True])
def test_tangent_yaw_circle_body_velocity_is_forward_speed(clockwise):
    radius, period = 3.0, 10.0
    w = 2 * math.pi / period
    tr = Trajectory(Circle([1, 2, 3], radius, period, clockwise=clockwise), YawTangent())
    sign = -1.0 if clockwise else 1.0
    b = tr.sample_many(np.linspace(0, 17, 50))
    np.testing.assert_allclose(
        b.states()[:, 4:], np.tile([radius * w, 0.0, 0.0, sign * w], (50, 1)), atol=1e-12
    )
    s = tr.sample(4.2)
    np.testing.assert_allclose(s.v_b, [radius * w, 0.0, 0.0, sign * w], atol=1e-12)
    # Geometry: on the circle, centripetal acceleration r w^2 towards the centre.
    np.testing.assert_allclose(np.linalg.norm(s.eta[:2] - [1, 2]), radius)
    np.testing.assert_allclose(s.eta_ddot[:2], -(w**2) * (s.eta[:2] - [1, 2]), atol=1e-12)


def test_look_at_centre_of_ccw_circle_flies_sideways_to_the_right():
    radius, period = 3.0, 10.0
    w = 2 * math.pi / period
    tr = Trajectory(Circle([1, 2, 3], radius, period), YawLookAt([1, 2, 0]))
    for t in (0.0, 3.3, 27.1):
        s = tr.sample(t)
        heading = np.array([math.cos(s.eta[3]), math.sin(s.eta[3])])
        to_centre = (np.array([1, 2]) - s.eta[:2]) / radius
        np.testing.assert_allclose(heading, to_centre, atol=1e-12)
        np.testing.assert_allclose(s.v_b, [0.0, -radius * w, 0.0, w], atol=1e-12)


def test_tangent_yaw_waypoints_has_no_sideways_body_velocity_while_moving():
    tr = TRAJ[("waypoints", "tangent")]
    b = tr.sample_many(np.linspace(0, tr.duration, 5001))
    vb = b.states()[:, 4:]
    speed_xy = np.hypot(b.eta_dot[:, 0], b.eta_dot[:, 1])
    moving = speed_xy > 0.1
    assert moving.mean() > 0.8
    np.testing.assert_allclose(vb[moving, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(vb[moving, 0], speed_xy[moving], rtol=1e-9)
    # v_b is R(psi)' eta_dot.
    for i in (10, 2000, 4000):
        np.testing.assert_allclose(vb[i], rotation(b.eta[i, 3]).T @ b.eta_dot[i], atol=1e-12)


def test_helix_and_figure_eight_geometry():
    r, period, climb = 2.0, 12.0, 0.2
    w = 2 * math.pi / period
    s = PATHS["helix"].evaluate(np.array([0.0, 3.0, 30.0]))
    th = w * np.array([0.0, 3.0, 30.0])
    np.testing.assert_allclose(s.p[:, 0], r * np.cos(th), atol=1e-12)
    np.testing.assert_allclose(s.p[:, 2], 1.0 + climb * np.array([0.0, 3.0, 30.0]))
    np.testing.assert_allclose(s.v[:, 2], climb)
    f = FigureEight([1, 1, 2], radius=4.0, period=20.0)
    t = np.linspace(0, 40, 77)
    th = 2 * math.pi / 20.0 * t
    s = f.evaluate(t)
    np.testing.assert_allclose(s.p[:, 0], 1 + 4 * np.sin(th), atol=1e-12)
    np.testing.assert_allclose(s.p[:, 1], 1 + 4 * np.sin(th) * np.cos(th), atol=1e-12)
    np.testing.assert_allclose(s.p[:, 2], 2.0)


# ----------------------------------------------------------------------------- line / waypoints


def test_line_endpoints_rest_and_peak_speed():
    start, end = np.array([1.0, -1.0, 2.0]), np.array([7.0, 3.0, 5.0])
    length = float(np.linalg.norm(end - start))
    line = Line(start, end, max_speed=1.2)
    T = line.duration
    s = line.evaluate(np.array([-2.0, 0.0, T, T + 3.0]))
    np.testing.assert_array_equal(s.p[0], start)
    np.testing.assert_array_equal(s.p[1], start)
    np.testing.assert_allclose(s.p[2], end, atol=1e-12)
    np.testing.assert_allclose(s.p[3], end, atol=1e-12)
    for arr in (s.v, s.a, s.j):
        np.testing.assert_allclose(arr, 0.0, atol=1e-12)
    dense = line.evaluate(np.linspace(0, T, 20001))
    speed = np.linalg.norm(dense.v, axis=1)
    assert speed.max() <= 1.2
    assert speed.max() == pytest.approx(1.2, rel=1e-6)  # shortest duration: limit is reached
    # Straight: every point lies on the segment, and the distance flown is the length.
    rel = dense.p - start
    cross = np.cross(rel, end - start)
    np.testing.assert_allclose(cross, 0.0, atol=1e-9)
    assert np.trapezoid(speed, dx=T / 20000) == pytest.approx(length, rel=1e-6)
    # Duration given: mean speed length/T.
    line2 = Line(start, end, duration=10.0)
    assert line2.duration == 10.0
    v = np.linalg.norm(line2.evaluate(np.linspace(0, 10, 20001)).v, axis=1)
    assert np.trapezoid(v, dx=10 / 20000) == pytest.approx(length, rel=1e-6)


def _check_waypoints(path: Waypoints, points: np.ndarray, max_speed: float, max_accel):
    T = path.duration
    ends = path.evaluate(np.array([-1.0, 0.0, T, T + 1.0]))
    np.testing.assert_allclose(ends.p[:2], points[[0, 0]], atol=1e-12)
    np.testing.assert_allclose(ends.p[2:], points[[-1, -1]], atol=1e-12)
    for arr in (ends.v, ends.a, ends.j):
        np.testing.assert_allclose(arr, 0.0, atol=1e-9)
    ts = np.linspace(0, T, 40001)
    dense = path.evaluate(ts)
    assert np.linalg.norm(dense.v, axis=1).max() <= max_speed
    if max_accel is not None:
        assert np.linalg.norm(dense.a, axis=1).max() <= max_accel
    # Passes through every waypoint (nearest dense sample within the sampling resolution).
    resolution = max_speed * (ts[1] - ts[0])
    for pt in points:
        assert np.min(np.linalg.norm(dense.p - pt, axis=1)) <= resolution
    # ... exactly at the knot times, with v, a, j continuous across each interior knot.
    knots = path.knot_times
    np.testing.assert_allclose(path.evaluate(knots).p, points, atol=1e-9)
    eps = 1e-9
    left, right = path.evaluate(knots[1:-1] - eps), path.evaluate(knots[1:-1] + eps)
    for name in ("v", "a", "j"):
        lv, rv = getattr(left, name), getattr(right, name)
        scale = 1.0 + np.max(np.abs(getattr(dense, name)))
        np.testing.assert_allclose(lv, rv, atol=1e-5 * scale, err_msg=name)


@pytest.mark.parametrize("spline", ["hermite", "min_snap"])
@settings(max_examples=20, deadline=None)
@given(
    data=st.lists(
        st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(0, 5)), min_size=2, max_size=6
    ),
    max_speed=st.floats(0.3, 5.0),
    max_accel=st.one_of(st.none(), st.floats(0.2, 3.0)),
)
def test_waypoints_properties(spline, data, max_speed, max_accel):
    points = np.array(data, dtype=float)
    assume(np.min(np.linalg.norm(np.diff(points, axis=0), axis=1)) >= 0.5)
    path = Waypoints(points, max_speed=max_speed, max_accel=max_accel, spline=spline)
    _check_waypoints(path, points, max_speed, max_accel)


def test_waypoints_snap_jumps_at_knots_for_hermite():
    """The C^3 check above is not vacuous: the 4th derivative (from jerk) does jump."""
    path = Waypoints(SQUARE, max_speed=2.0)
    k = path.knot_times[1]
    h = 1e-4
    snap_left = (path.evaluate(np.array([k - h])).j - path.evaluate(np.array([k - 2 * h])).j) / h
    snap_right = (path.evaluate(np.array([k + 2 * h])).j - path.evaluate(np.array([k + h])).j) / h
    assert np.max(np.abs(snap_left - snap_right)) > 1e-3


def test_waypoints_two_points_is_a_straight_rest_to_rest_segment():
    path = Waypoints([[0, 0, 0], [3, 4, 0]], max_speed=1.0)
    s = path.evaluate(np.linspace(0, path.duration, 2001))
    np.testing.assert_allclose(np.cross(s.p, [3, 4, 0]), 0.0, atol=1e-9)
    assert np.linalg.norm(s.v, axis=1).max() == pytest.approx(1.0, rel=1e-4)


# ----------------------------------------------------------------------------- bounds


def test_circle_bounds_equal_analytic_sups():
    r, period = 3.0, 10.0
    w = 2 * math.pi / period
    fixed = Trajectory(Circle([1, 2, 3], r, period), YawFixed(0.0)).bounds()
    assert fixed.eta_sup == pytest.approx(2 + r, rel=1e-9)
    assert fixed.eta_dot_sup == pytest.approx(r * w, rel=1e-5)
    assert fixed.eta_ddot_sup == pytest.approx(r * w**2, rel=1e-5)
    # Small fast circle with tangent yaw: the yaw rate w dominates r w.
    small = Trajectory(Circle([0, 0, 1], 0.5, 4.0), YawTangent()).bounds()
    assert small.eta_dot_sup == pytest.approx(2 * math.pi / 4.0, rel=1e-9)
    assert small.eta_ddot_sup == pytest.approx(0.5 * (2 * math.pi / 4.0) ** 2, rel=1e-5)
    helix = Trajectory(Helix([0, 0, 1], 1.0, 100.0, climb_rate=0.5), YawFixed(0.0)).bounds()
    assert helix.eta_dot_sup == pytest.approx(0.5, rel=1e-9)


# ----------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: Circle([0, 0, 1], -1, 10), r"circle: radius must be > 0 m, got -1"),
        (lambda: Circle([0, 0, 1], 1, 0), r"circle: period must be > 0 s"),
        (lambda: Circle([0, 0], 1, 10), r"circle: center must be a 3-vector"),
        (lambda: Circle([0, float("nan"), 1], 1, 10), r"circle: center must have finite"),
        (lambda: Circle([0, 0, 1], 1, 10, phase=float("inf")), r"circle: phase must be finite"),
        (lambda: Helix([0, 0, 1], 1, 10, climb_rate="up"), r"helix: climb_rate must be a number"),
        (lambda: FigureEight([0, 0, 1], 0, 10), r"figure_eight: radius must be > 0 m"),
        (lambda: Line([0, 0, 0], [1, 0, 0]), r"line: give exactly one of duration"),
        (lambda: Line([0, 0, 0], [1, 0, 0], 1, 1), r"line: give exactly one of duration"),
        (lambda: Line([0, 0, 0], [1, 0, 0], max_speed=-2), r"line: max_speed must be > 0 m/s"),
        (lambda: Line([0, 0, 0], [0, 0, 0], duration=2), r"line: start and end must differ"),
        (lambda: Hover([0, 0]), r"hover: position must be a 3-vector"),
        (lambda: Waypoints([[0, 0, 0]], 1.0), r"waypoints: points needs at least 2"),
        (lambda: Waypoints([[0, 0, 0], [1, 1]], 1.0), r"waypoints: points must be a list"),
        (lambda: Waypoints([[0, 0, 0], [0, 0, 0]], 1.0), r"waypoints: points 0 and 1 coincide"),
        (lambda: Waypoints([[0, 0, 0], [1, 0, 0]], 0.0), r"waypoints: max_speed must be > 0"),
        (lambda: Waypoints([[0, 0, 0], [1, 0, 0]], 1, -1), r"waypoints: max_accel must be > 0"),
        (lambda: YawFixed(float("nan")), r"yaw fixed: yaw must be finite"),
        (lambda: YawLookAt([1.0]), r"yaw look_at: point must be a 2-vector or 3-vector"),
        (lambda: YawTangent(min_speed=0), r"yaw tangent: min_speed must be > 0"),
        (lambda: make_trajectory("spiral", None), r"unknown trajectory kind 'spiral'"),
        (
            lambda: make_trajectory("circle", YawTangent(), center=[0, 0, 1], radius=-1, period=5),
            r"circle: radius must be > 0 m, got -1",
        ),
        (
            lambda: make_trajectory("circle", None, center=[0, 0, 1], radius=1, periode=5),
            r"circle: unknown parameter\(s\) \['periode'\]",
        ),
        (
            lambda: make_trajectory("helix", None, center=[0, 0, 1], radius=1, period=5),
            r"helix: missing required parameter\(s\) \['climb_rate'\]",
        ),
        (lambda: make_trajectory("hover", "tangent", position=[0, 0, 1]), r"hover: yaw must be"),
        (lambda: make_yaw("spin"), r"unknown yaw mode 'spin'"),
    ],
)
def test_bad_parameters_raise_value_error_naming_them(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_make_trajectory_builds_each_kind():
    specs = {
        "hover": {"position": [1, 2, 3]},
        "line": {"start": [0, 0, 1], "end": [2, 0, 1], "max_speed": 1.0},
        "circle": {"center": [0, 0, 1], "radius": 2.0, "period": 10.0, "phase": 0.5},
        "figure_eight": {"center": [0, 0, 1], "radius": 2.0, "period": 10.0},
        "helix": {"center": [0, 0, 1], "radius": 2.0, "period": 10.0, "climb_rate": 0.1},
        "waypoints": {"points": [[0, 0, 1], [2, 0, 1], [2, 2, 1]], "max_speed": 1.0},
    }
    for kind, params in specs.items():
        tr = make_trajectory(kind, make_yaw("tangent"), **params)
        assert isinstance(tr, Trajectory)
        b = tr.sample_many(np.linspace(0, 5, 11))
        assert b.eta.shape == (11, 4) and np.all(np.isfinite(b.eta_ddot))
    circle = make_trajectory("circle", make_yaw("fixed", yaw=0.3), **specs["circle"])
    s = circle.sample(2.5)
    th = 0.5 + 2 * math.pi / 10.0 * 2.5
    np.testing.assert_allclose(s.eta, [2 * math.cos(th), 2 * math.sin(th), 1.0, 0.3], atol=1e-12)
    assert circle.duration == 10.0
    assert make_trajectory("hover", None, position=[0, 0, 1]).duration is None
