"""controller.velocity_bias: the reported velocity held to the reported position."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.frames import world_to_body_enu
from controller.velocity_bias import MAX_GAP_S, VelocityBiasObserver


def _state(p: np.ndarray, v_world: np.ndarray, psi: float) -> np.ndarray:
    vb = world_to_body_enu(v_world, psi)
    return np.array([p[0], p[1], p[2], psi, vb[0], vb[1], vb[2], 0.3])


def _circle(t: float) -> tuple[np.ndarray, np.ndarray, float]:
    """A 2 m circle at 0.63 m/s with a climb, nose along the path (ENU)."""
    w = 2 * math.pi / 20.0
    p = np.array([2 * math.cos(w * t), 2 * math.sin(w * t), 1.5 + 0.1 * t])
    v = np.array([-2 * w * math.sin(w * t), 2 * w * math.cos(w * t), 0.1])
    return p, v, w * t + math.pi / 2


def test_a_consistent_vehicle_has_no_bias_and_is_left_alone():
    obs = VelocityBiasObserver(2.0)
    for k in range(400):
        p, v, psi = _circle(0.05 * k)
        x = _state(p, v, psi)
        obs.update(0.05 * k, x)
    assert np.abs(obs.bias).max() < 2e-3, obs.bias  # the trapezoid's error on a curve
    np.testing.assert_allclose(obs.correct(x), x, atol=2e-3)


def test_a_velocity_offset_from_the_position_derivative_is_found_and_removed():
    """Velocity reported 0.25 m/s low in x and 0.1 m/s high in z (world), as PX4 SIH's."""
    bias = np.array([0.25, 0.0, -0.1])
    obs = VelocityBiasObserver(2.0)
    for k in range(400):  # 20 s = 10 time constants
        p, v, psi = _circle(0.05 * k)
        x_rep = _state(p, v - bias, psi)
        obs.update(0.05 * k, x_rep)
    np.testing.assert_allclose(obs.bias, bias, atol=3e-3)
    p, v, psi = _circle(0.05 * 399)
    np.testing.assert_allclose(obs.correct(x_rep), _state(p, v, psi), atol=3e-3)


def test_the_bias_follows_at_its_time_constant():
    obs = VelocityBiasObserver(2.0)
    for k in range(41):  # 2 s of a 0.2 m/s offset: 1 - 1/e of it
        obs.update(0.05 * k, _state(np.array([0.2 * 0.05 * k, 0, 1]), np.zeros(3), 0.0))
    assert obs.bias[0] == pytest.approx(0.2 * (1 - math.exp(-1.0)), rel=1e-6)


def test_jumps_are_clipped_and_gaps_restart_it():
    obs = VelocityBiasObserver(1.0, max_bias=0.5)
    obs.update(0.0, _state(np.zeros(3), np.zeros(3), 0.0))
    for k in range(1, 200):  # the position runs away at 5 m/s: clipped at 0.5
        obs.update(0.05 * k, _state(np.array([0.25 * k, 0, 0]), np.zeros(3), 0.0))
    assert obs.bias[0] == pytest.approx(0.5)
    b = obs.bias.copy()
    t = 0.05 * 199 + MAX_GAP_S + 0.1  # a gap: that interval is not used
    obs.update(t, _state(np.array([100.0, 0, 0]), np.zeros(3), 0.0))
    np.testing.assert_array_equal(obs.bias, b)
    obs.reset()
    obs.update(t + 0.05, _state(np.array([-100.0, 0, 0]), np.zeros(3), 0.0))
    np.testing.assert_array_equal(obs.bias, b)
    with pytest.raises(ValueError, match="time_constant_s"):
        VelocityBiasObserver(0.0)
