"""The auxiliary law h(x), V and constraint (1d) checked against automatic differentiation.

The reference is written independently here as a CasADi expression of t; its derivatives come
from CasADi's autodiff, and dV/dt along the flow is differentiated by CasADi as well.
"""

import casadi as ca
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.lyapunov import (
    LbscGains,
    auxiliary_law,
    constraint_margin,
    lyapunov_value,
    tracking_errors,
)
from controller.model import QuadModel, dynamics
from controller.model_casadi import rotation_casadi
from controller.reference import RefSample

_t = ca.SX.sym("t")
_eta_r = ca.vertcat(
    2.0 * ca.sin(0.4 * _t),
    1.5 * ca.cos(0.3 * _t),
    1.5 + 0.3 * ca.sin(0.7 * _t),
    0.5 * ca.sin(0.2 * _t),
)
_eta_r_dot = ca.jacobian(_eta_r, _t)
_eta_r_ddot = ca.jacobian(_eta_r_dot, _t)
_REF = ca.Function("ref", [_t], [_eta_r, _eta_r_dot, _eta_r_ddot])


def _ref_sample(t: float) -> RefSample:
    e, ed, edd = (np.array(v).ravel() for v in _REF(t))
    return RefSample(t, e, ed, edd)


def _vdot_function(model: QuadModel, gains: LbscGains) -> ca.Function:
    """dV/dt(x, u, t) = dV/dx f(x, u) + dV/dt by CasADi autodiff (no wrap: |yaw error| < pi)."""
    x = ca.SX.sym("x", 8)
    u = ca.SX.sym("u", 4)
    z1 = _eta_r - x[0:4]
    z2 = _eta_r_dot - rotation_casadi(x[3]) @ x[4:8] + gains.alpha1 * z1
    V = 0.5 * ca.dot(z1, z1) + 0.5 * ca.dot(z2, z2)
    f = ca.vertcat(rotation_casadi(x[3]) @ x[4:8], ca.DM(model.S) @ x[4:8] + ca.DM(model.F) @ u)
    vdot = ca.jacobian(V, x) @ f + ca.jacobian(V, _t)
    return ca.Function("vdot", [x, u, _t], [vdot, V])


MODELS = [
    QuadModel(),
    QuadModel(
        S=-np.diag([1.0, 1.3, 2.0, 4.0]) + 0.05 * np.ones((4, 4)),
        F=np.diag([1.2, 1.0, 2.5, 4.0]) + 0.02 * np.ones((4, 4)),
        u_max=2.0,
    ),
]

state = st.lists(st.floats(-3, 3, allow_nan=False), min_size=8, max_size=8)


@settings(max_examples=150, deadline=None)
@given(
    state,
    st.floats(0, 60),
    st.floats(0.1, 3.0),
    st.floats(0.1, 3.0),
    st.sampled_from([0, 1]),
)
def test_dvdt_identity_under_auxiliary_law(xs, t, a1, a2, which):
    model, gains = MODELS[which], LbscGains(a1, a2)
    x = np.array(xs)
    ref = _ref_sample(t)
    x[3] = ref.eta[3] + 0.9 * np.sin(xs[3])  # keep |yaw error| < pi (no wrap in the CasADi V)
    h = auxiliary_law(x, ref, model, gains)
    vdot, V = (float(v) for v in _vdot_function(model, gains)(x, h, t))
    z1, z2 = tracking_errors(x, ref, gains)
    assert (
        np.float64(lyapunov_value(x, ref, gains)).item() == V
        or abs(V - lyapunov_value(x, ref, gains)) < 1e-9
    )
    expected = -a1 * z1 @ z1 - a2 * z2 @ z2
    assert abs(vdot - expected) <= 1e-8 * max(1.0, abs(expected))


@settings(max_examples=150, deadline=None)
@given(
    state,
    st.lists(st.floats(-2, 2), min_size=4, max_size=4),
    st.floats(0, 60),
    st.sampled_from([0, 1]),
)
def test_constraint_reduction_matches_autodiff(xs, us, t, which):
    """(1d): dV/dt(x, u0) <= dV/dt(x, h(x))  <=>  z2' R F (u0 - h) >= 0, with equal magnitudes."""
    model, gains = MODELS[which], LbscGains(1.0, 1.0)
    x = np.array(xs)
    ref = _ref_sample(t)
    x[3] = ref.eta[3] + 0.9 * np.sin(xs[3])
    u0 = np.array(us)
    h = auxiliary_law(x, ref, model, gains)
    fvd = _vdot_function(model, gains)
    vdot_u = float(fvd(x, u0, t)[0])
    vdot_h = float(fvd(x, h, t)[0])
    margin = constraint_margin(u0, x, ref, model, gains)
    assert abs((vdot_h - vdot_u) - margin) <= 1e-8 * max(1.0, abs(margin))


def test_yaw_error_is_wrapped():
    ref = RefSample(0.0, np.array([0, 0, 0, 3.1]), np.zeros(4), np.zeros(4))
    x = np.array([0, 0, 0, -3.1, 0, 0, 0, 0])
    z1, _ = tracking_errors(x, ref, LbscGains())
    assert abs(z1[3] - (6.2 - 2 * np.pi)) < 1e-12


def test_closed_loop_lbsc_converges_on_model():
    """Unsaturated h(x) on the model drives V to ~0 (exponentially)."""
    from controller.model import rk4_step

    model, gains = QuadModel(), LbscGains(1.0, 1.0)
    x = np.array([1.0, -1.0, 0.5, 0.5, 0, 0, 0, 0])
    v0 = lyapunov_value(x, _ref_sample(0.0), gains)
    dt = 0.01
    for k in range(1500):
        t = k * dt
        h = auxiliary_law(x, _ref_sample(t), model, gains)
        x = rk4_step(x, h, dt, model)
    assert lyapunov_value(x, _ref_sample(15.0), gains) < 1e-4 * v0
    assert np.all(np.isfinite(dynamics(x, h, model)))
