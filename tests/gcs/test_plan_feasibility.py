"""Feasibility of references against the model: hand-computed circle demands, the
auxiliary law at zero error, the warning/refusal thresholds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import trajectories as tr
from controller.lyapunov import LbscGains, auxiliary_law
from controller.model import QuadModel
from controller.reference import RefBatch, Reference
from gcs.plan import REFUSE_FACTOR, reference_feasibility
from gcs.plan.feasibility import body_velocity_and_input, speed_limits


def demands(feas) -> dict[str, object]:
    return {d.quantity: d for d in feas.demands}


@pytest.mark.parametrize("r, T", [(2.0, 20.0), (1.0, 8.0), (3.0, 40.0)])
def test_circle_tangent_yaw_matches_hand_computation(r, T):
    model = QuadModel()  # tau (0.5, 0.5, 1/3, 0.2), unit gains, u_max 1
    ref = tr.Trajectory(tr.Circle([0.0, 0.0, 1.5], r, T), tr.YawTangent())
    d = demands(reference_feasibility(ref, model, 0.0, T))
    v, w = 2 * math.pi * r / T, 2 * math.pi / T
    # nose along the path: all the speed is forward, none sideways; constant body velocity,
    # so the zero-error input is -F^-1 S v = v for unit-gain loops
    assert d["forward speed"].peak == pytest.approx(v, rel=1e-9)
    assert d["left speed"].peak == pytest.approx(0.0, abs=1e-9)
    assert d["yaw rate"].peak == pytest.approx(w, rel=1e-9)
    assert d["input u_x (forward)"].peak == pytest.approx(v, rel=1e-9)
    assert d["input u_psi (yaw)"].peak == pytest.approx(w, rel=1e-9)
    assert d["input u_y (left)"].peak == pytest.approx(0.0, abs=1e-9)


def test_circle_fixed_yaw_needs_the_lead_of_the_velocity_loop():
    tau = 0.5
    model = QuadModel.from_time_constants((tau, tau, 1 / 3, 0.2), (1, 1, 1, 1), 1.0)
    r, T = 2.0, 20.0
    ref = tr.Trajectory(tr.Circle([0.0, 0.0, 1.5], r, T), tr.YawFixed(0.0))
    d = demands(reference_feasibility(ref, model, 0.0, T))
    v, w = 2 * math.pi * r / T, 2 * math.pi / T
    # body velocity = world velocity, a rotating vector of size v; the first-order loop needs
    # u = v + tau v_dot, amplitude v sqrt(1 + (tau w)^2) per axis
    amp = v * math.sqrt(1 + (tau * w) ** 2)
    assert d["forward speed"].peak == pytest.approx(v, rel=1e-6)
    assert d["left speed"].peak == pytest.approx(v, rel=1e-6)
    assert d["input u_x (forward)"].peak == pytest.approx(amp, rel=1e-6)
    assert d["input u_y (left)"].peak == pytest.approx(amp, rel=1e-6)
    assert d["yaw rate"].peak == 0.0


def test_gain_scales_the_input_and_the_speed_limit():
    model = QuadModel.from_time_constants((0.5, 0.5, 1 / 3, 0.2), (2, 2, 1, 1), 1.0)
    np.testing.assert_allclose(speed_limits(model), [2, 2, 1, 1])
    ref = tr.Trajectory(tr.Circle([0.0, 0.0, 1.5], 2.0, 20.0), tr.YawTangent())
    d = demands(reference_feasibility(ref, model, 0.0, 20.0))
    assert d["input u_x (forward)"].peak == pytest.approx(0.2 * math.pi / 2, rel=1e-9)  # v / gain
    assert d["forward speed"].limit == pytest.approx(2.0)


def test_feedforward_equals_the_auxiliary_law_at_zero_error():
    model = QuadModel.from_time_constants((0.4, 0.6, 0.3, 0.25), (1.2, 0.9, 1, 1.1), 1.0)
    pts = [[0, 0, 1.5], [3, 0, 1.5], [3, 3, 2.5], [0, 3, 2.0]]
    ref = tr.Trajectory(tr.Waypoints(pts, max_speed=0.8), tr.YawLookAt([1.5, 1.5, 0.0]))
    ts = np.linspace(0.0, ref.duration, 37)
    b = ref.sample_many(ts)
    _, u = body_velocity_and_input(b.eta, b.eta_dot, b.eta_ddot, model)
    for gains in (LbscGains(1.0, 1.0), LbscGains(0.3, 2.0)):  # z1 = z2 = 0: gains drop out
        for i in range(ts.size):
            h = auxiliary_law(b[i].state, b[i], model, gains)
            np.testing.assert_allclose(u[i], h, atol=1e-9)


def test_thresholds_warning_above_the_limit_refused_above_the_factor():
    model = QuadModel()
    r = 2.0

    def circle(v: float) -> Reference:
        return tr.Trajectory(tr.Circle([0.0, 0.0, 1.5], r, 2 * math.pi * r / v), tr.YawFixed(0))

    ok = reference_feasibility(circle(0.5), model, 0.0, 10.0)
    assert not ok.warnings and not ok.refused
    lag = reference_feasibility(circle(2.0), model, 0.0, 10.0)
    assert lag.warnings and not lag.refused
    assert {d.quantity for d in lag.warnings} >= {"forward speed", "input u_x (forward)"}
    far = reference_feasibility(circle(1.05 * REFUSE_FACTOR), model, 0.0, 10.0)
    assert any(d.quantity == "forward speed" for d in far.refused)


class _Blowup(Reference):
    """A reference whose yaw rate is not finite at t = 1 s."""

    duration = 2.0

    def sample_many(self, ts: np.ndarray) -> RefBatch:
        ts = np.asarray(ts, dtype=float)
        n = ts.size
        eta = np.zeros((n, 4))
        eta[:, 2] = 1.5
        ed = np.zeros((n, 4))
        ed[:, 3] = np.where(np.abs(ts - 1.0) < 1e-3, np.inf, 0.1)
        return RefBatch(ts, eta, ed, np.zeros((n, 4)))


def test_not_finite_demand_is_refused_with_its_time():
    feas = reference_feasibility(_Blowup(), QuadModel(), 0.0, 2.0)
    yaw = next(d for d in feas.refused if d.quantity == "yaw rate")
    assert math.isinf(yaw.peak) and yaw.t == pytest.approx(1.0, abs=2e-3)
    assert "not finite" in yaw.describe()
