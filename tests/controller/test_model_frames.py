"""Model and frame conversions against hand-worked cases."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import frames
from controller.model import QuadModel, dynamics, rk4_step, rotation

finite = st.floats(-50, 50, allow_nan=False)


def test_default_model_is_first_order_velocity_loops():
    m = QuadModel()
    np.testing.assert_allclose(np.diag(m.S), [-2.0, -2.0, -3.0, -5.0])
    np.testing.assert_allclose(np.diag(m.F), [2.0, 2.0, 3.0, 5.0])
    np.testing.assert_allclose(m.u_max, [1, 1, 1, 1])


def test_dynamics_hand_worked():
    # Heading north (psi = 90 deg ENU), flying 1 m/s forward, 0.5 m/s up, commanding 1 m/s left.
    m = QuadModel()
    x = np.array([0, 0, 0, math.pi / 2, 1.0, 0.0, 0.5, 0.0])
    xdot = dynamics(x, np.array([0.0, 1.0, 0.5, 0.0]), m)
    # Forward is north (+y ENU).
    np.testing.assert_allclose(xdot[:4], [0.0, 1.0, 0.5, 0.0], atol=1e-12)
    # u_dot = -2*1 + 0 ; v_dot = 2*1 ; w_dot = -3*0.5 + 3*0.5 = 0
    np.testing.assert_allclose(xdot[4:], [-2.0, 2.0, 0.0, 0.0], atol=1e-12)


def test_first_order_step_response_matches_exponential():
    m = QuadModel()
    x = np.zeros(8)
    u = np.array([1.0, 0.0, 0.0, 0.0])
    for _ in range(100):
        x = rk4_step(x, u, 0.01, m)
    # after 1 s with tau = 0.5 s: v = 1 - exp(-2), position = t - tau (1 - exp(-t/tau))
    assert x[4] == pytest.approx(1 - math.exp(-2.0), abs=1e-6)
    assert x[0] == pytest.approx(1.0 - 0.5 * (1 - math.exp(-2.0)), abs=1e-6)


def test_full_matrix_and_bad_shapes():
    S = -np.eye(4) * 2 + 0.1 * np.ones((4, 4))
    QuadModel(S=S, F=np.eye(4), u_max=[1, 1, 1, 0.5])
    with pytest.raises(ValueError, match="u_max"):
        QuadModel(u_max=[1, 1, 0, 1])
    with pytest.raises(ValueError, match="S must be"):
        QuadModel(S=np.eye(3))
    with pytest.raises(ValueError, match="invertible"):
        QuadModel(F=np.zeros(4))


def test_rotation_orthonormal():
    R = rotation(0.7)
    np.testing.assert_allclose(R.T @ R, np.eye(4), atol=1e-12)


def test_frames_hand_worked():
    # ENU (1 east, 2 north, 3 up) is NED (2 north, 1 east, -3 down)
    np.testing.assert_allclose(frames.enu_to_ned([1, 2, 3]), [2, 1, -3])
    # yaw east in ENU (0) is 90 deg in NED; north (pi/2 ENU) is 0 NED
    assert frames.yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)
    assert frames.yaw_enu_to_ned(math.pi / 2) == pytest.approx(0.0)
    # forward 1, left 2, up 3, CCW yaw rate 0.5 -> FRD forward 1, right -2, down -3, CW -0.5
    assert frames.command_to_body_ned_setpoint(np.array([1, 2, 3, 0.5])) == (1, -2, -3, -0.5)
    # Vehicle facing north (NED yaw 0), moving north at 1 m/s: body forward 1
    x = frames.state_from_ned(np.array([5, 0, -2]), np.array([1, 0, 0]), 0.0, 0.1)
    np.testing.assert_allclose(x, [0, 5, 2, math.pi / 2, 1, 0, 0, -0.1], atol=1e-12)
    # LOCAL_NED velocity east 1 m/s while heading north: the body sees it as "right" = -left
    u = frames.local_ned_velocity_to_command(np.array([0, 1, 0]), 0.0, math.pi / 2)
    np.testing.assert_allclose(u, [0, -1, 0, 0], atol=1e-12)


def test_wrap_angle():
    assert frames.wrap_angle(math.pi) == pytest.approx(math.pi)
    assert frames.wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert frames.wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


@settings(max_examples=200, deadline=None)
@given(st.lists(finite, min_size=8, max_size=8), st.floats(-math.pi + 1e-6, math.pi))
def test_state_round_trip(vals, psi):
    x = np.array(vals)
    x[3] = psi
    back = frames.state_from_ned(*frames.state_to_ned(x))
    np.testing.assert_allclose(back[[0, 1, 2, 4, 5, 6, 7]], x[[0, 1, 2, 4, 5, 6, 7]], atol=1e-9)
    assert abs(frames.wrap_angle(back[3] - x[3])) < 1e-9


@settings(max_examples=100, deadline=None)
@given(st.lists(finite, min_size=4, max_size=4))
def test_command_round_trip(u):
    sp = frames.command_to_body_ned_setpoint(np.array(u))
    np.testing.assert_allclose(frames.body_ned_setpoint_to_command(*sp), u)


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_scalar_matches_array_path(a):
    w = frames.wrap_angle(a)
    arr = frames.wrap_angle(np.array([a]))[0]
    assert -math.pi < w <= math.pi
    assert abs(math.remainder(w - a, 2 * math.pi)) < 1e-9
    assert abs(math.remainder(w - arr, 2 * math.pi)) < 1e-12


@pytest.mark.parametrize("seed", range(5))
def test_rk4_step_equals_rk4_of_the_matrix_dynamics(seed: int) -> None:
    """The float-wise RK4 is the textbook RK4 of ``dynamics`` (full S and F, a disturbance,
    sub-steps), to rounding."""
    rng = np.random.default_rng(seed)
    S = -np.eye(4) * rng.uniform(0.5, 5.0) + rng.normal(scale=0.3, size=(4, 4))
    F = np.eye(4) * rng.uniform(0.5, 5.0) + rng.normal(scale=0.3, size=(4, 4))
    m = QuadModel(S=S, F=F)
    x, u, d = rng.normal(size=8), rng.normal(size=4), rng.normal(size=4)
    for substeps in (1, 3):
        h = 0.02 / substeps
        ref = x.copy()
        for _ in range(substeps):
            def f(y: np.ndarray) -> np.ndarray:
                return dynamics(y, u, m) + np.concatenate([np.zeros(4), d])

            k1 = f(ref)
            k2 = f(ref + 0.5 * h * k1)
            k3 = f(ref + 0.5 * h * k2)
            k4 = f(ref + h * k3)
            ref = ref + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        got = rk4_step(x, u, 0.02, m, substeps, d)
        np.testing.assert_allclose(got, ref, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(rk4_step(x, u, 0.02, m), rk4_step(x, u, 0.02, m, 1, np.zeros(4)))
