"""Theorem 1's condition (2) on a hand-computed example, and the gain search."""

import math

import numpy as np
import pytest

from controller.lyapunov import LbscGains
from controller.model import QuadModel
from controller.reference import LemmaBounds, RefSample
from controller.theorem import roa_radius, search_gains, theorem1_check, theorem1_terms


def test_hand_computed_example():
    # F = diag(4), S = -diag(0.5): fbar = 0.25, sbar = 0.5
    model = QuadModel(S=-0.5 * np.eye(4), F=4.0 * np.eye(4), u_max=3.0)
    gains = LbscGains(0.5, 1.0)
    bounds = LemmaBounds(eta_sup=2.0, eta_dot_sup=0.2, eta_ddot_sup=0.1)
    r = theorem1_terms(model, gains, bounds, z1_norm=0.4, z2_norm=0.3)
    l = 0.2 + 0.3 + 0.5 * 0.4  # 0.7
    m = 1.5 * 0.3 + (1 - 0.25) * 0.4  # 0.75
    lhs = math.sqrt(2) * 0.25 * (0.5 * l + 0.1 + 2 * math.sqrt(2) * l**2 + m)
    assert r.terms["l"] == pytest.approx(l)
    assert r.terms["m"] == pytest.approx(m)
    assert r.lhs == pytest.approx(lhs)  # 0.9158...
    assert r.satisfied and r.margin == pytest.approx(3.0 - lhs)


def test_check_from_states_matches_terms():
    model, gains = QuadModel(u_max=50.0), LbscGains(1.0, 2.0)
    ref = RefSample(0.0, np.array([1.0, 0, 1, 0]), np.array([0.5, 0, 0, 0]), np.zeros(4))
    x0 = np.array([0, 0, 1, 0, 0, 0, 0, 0.0])
    r = theorem1_check(model, gains, LemmaBounds(1, 0.5, 0.1), x0, ref)
    # z1 = [1,0,0,0], z2 = [0.5,0,0,0] + 1*z1 = [1.5,0,0,0]
    assert r.terms["z1_norm"] == pytest.approx(1.0)
    assert r.terms["z2_norm"] == pytest.approx(1.5)


def test_default_vehicle_does_not_meet_theorem_even_at_zero_error():
    """Honest finding: with u_max = 1 and sbar = 5, (2) fails already from the reference speed."""
    r = theorem1_terms(QuadModel(), LbscGains(), LemmaBounds(2, 0.63, 0.2), 0.0, 0.0)
    assert not r.satisfied


def test_gain_search_finds_larger_roa_than_a_bad_choice():
    model = QuadModel(S=-0.5 * np.eye(4), F=4.0 * np.eye(4), u_max=3.0)
    bounds = LemmaBounds(2.0, 0.2, 0.1)
    res = search_gains(model, bounds)
    assert res.feasible and res.roa_radius > 0
    assert res.roa_radius >= roa_radius(model, LbscGains(3.0, 3.0), bounds)
    # the reported radius really satisfies (2) and slightly more does not
    g = LbscGains(res.alpha1, res.alpha2)
    r = res.roa_radius
    assert theorem1_terms(model, g, bounds, r, g.alpha1 * r).conservative_satisfied
    assert not theorem1_terms(
        model, g, bounds, r * 1.01 + 1e-6, g.alpha1 * (r * 1.01 + 1e-6)
    ).conservative_satisfied
