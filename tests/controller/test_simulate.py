"""Offline closed loop (controller.simulate) against closed-form physics and hand-made cases."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from controller.lbsc import LbscController
from controller.lyapunov import LbscGains
from controller.model import QuadModel
from controller.obstacles import Obstacle
from controller.reference import RefBatch, Reference
from controller.simulate import GustModel, simulate
from controller.trajectories import Circle, Hover, Trajectory, YawFixed, YawTangent

PAPER_S = np.diag([-2.0, -2.0, -3.0, -5.0])
PAPER_F = np.diag([2.0, 2.0, 3.0, 5.0])


def paper_model(u_max: float = 1.0) -> QuadModel:
    return QuadModel(S=PAPER_S, F=PAPER_F, u_max=u_max)


@dataclass
class _Rec:
    u: np.ndarray
    fallback: bool = False
    solve_ms: float = 0.5


class ConstantInput:
    """A controller that always commands the same input (records optional fallbacks)."""

    def __init__(self, model: QuadModel, u, fallback_steps=(), override=None) -> None:
        self.model = model
        self.u = np.asarray(u, dtype=float)
        self.k = 0
        self.fallback_steps = set(fallback_steps)
        self.override = override or {}

    def reset(self) -> None:
        self.k = 0

    def step(self, x, t, reference):
        u = np.asarray(self.override.get(self.k, self.u), dtype=float)
        rec = _Rec(u=u, fallback=self.k in self.fallback_steps)
        self.k += 1
        return rec


class ConstantVelocityRef(Reference):
    """eta_r(t) = p0 + v t, yaw psi_r constant (unwrapped value allowed)."""

    def __init__(self, p0, v, psi) -> None:
        self.p0, self.v, self.psi = np.asarray(p0, float), np.asarray(v, float), float(psi)
        self.duration = None

    def sample_many(self, ts) -> RefBatch:
        ts = np.atleast_1d(np.asarray(ts, float))
        n = ts.size
        pos = self.p0[None, :] + ts[:, None] * self.v[None, :]
        eta = np.column_stack([pos, np.full(n, self.psi)])
        eta_dot = np.column_stack([np.tile(self.v, (n, 1)), np.zeros(n)])
        return RefBatch(ts, eta, eta_dot, np.zeros((n, 4)))


# ----------------------------------------------------------------------------- LBSC closed loop


def test_lbsc_unsaturated_converges_and_v_decays_like_theory():
    """With u = h(x) unsaturated and alpha1 = alpha2 = 1, dV/dt = -|z1|^2 - |z2|^2 = -2V, so
    V(t) = V(0) exp(-2t) in continuous time; the ZOH loop at delta = 0.01 s must follow it."""
    model = paper_model(u_max=100.0)
    ctrl = LbscController(model, LbscGains(1.0, 1.0), horizon_steps=1, delta=0.01)
    ref = Trajectory(Circle((0.0, 0.0, 1.5), 2.0, 20.0), YawTangent())
    r0 = ref.sample(0.0)
    x0 = np.r_[r0.eta + np.array([0.6, -0.5, -0.4, 0.7]), np.zeros(4)]
    res = simulate(ctrl, ref, None, x0, duration_s=12.0, delta=0.01)
    assert not res.diverged
    assert res.u_max_violations == 0
    assert np.max(np.abs(res.u)) < 100.0  # really unsaturated
    assert res.pos_err[0] == pytest.approx(np.linalg.norm([0.6, 0.5, 0.4]))
    assert res.final_err_m < 1e-4
    assert abs(res.yaw_err[-1]) < 1e-4
    sel = res.t <= 4.0
    rate = np.polyfit(res.t[sel], np.log(res.V[sel]), 1)[0]
    assert rate == pytest.approx(-2.0, rel=0.02)  # the ZOH lag slows it by < 2 %
    predicted = res.V[0] * np.exp(-2.0 * res.t[sel])
    np.testing.assert_allclose(res.V[sel], predicted, rtol=0.06)


def test_lbsc_saturated_still_bounded_inputs():
    model = paper_model(u_max=1.0)
    ctrl = LbscController(model, horizon_steps=1)
    ref = Trajectory(Circle((0.0, 0.0, 1.5), 2.0, 20.0), YawTangent())
    x0 = np.r_[ref.sample(0.0).eta + [-2.0, -2.0, -1.0, 1.0], np.zeros(4)]
    res = simulate(ctrl, ref, model, x0, 20.0, 0.05)
    assert res.u_max_violations == 0
    assert np.max(res.max_abs_u) == pytest.approx(1.0)  # the bound was reached
    assert res.final_err_m < 0.05


# ----------------------------------------------------------------------------- wind


@pytest.mark.parametrize("psi0", [0.0, 1.0])
@pytest.mark.parametrize("mismatch", [None, 2.0])
def test_wind_zero_input_drifts_with_the_air(psi0, mismatch):
    """Zero command, vehicle at rest: the air-relative velocity loop decays, so the ground
    velocity goes to the wind, first order with each axis's time constant tau = -1/S_ii
    (halved by mismatch = 2): p(t) = p0 + w (t - tau (1 - exp(-t/tau)))."""
    model = paper_model()
    wind = np.array([0.6, -0.3, 0.2])
    x0 = np.array([1.0, 2.0, 3.0, psi0, 0, 0, 0, 0])
    ref = Trajectory(Hover((0.0, 0.0, 1.0)), YawFixed(0.0))
    res = simulate(ConstantInput(model, np.zeros(4)), ref, None, x0, 6.0, 0.05, wind=wind,
                   mismatch=mismatch)
    scale = 1.0 if mismatch is None else mismatch
    tau = np.array([0.5, 0.5, 1.0 / 3.0]) / scale  # world x, y share tau (S_xx = S_yy)
    t_end = res.t_fine[-1]
    expected = x0[0:3] + wind * (t_end - tau * (1.0 - np.exp(-t_end / tau)))
    np.testing.assert_allclose(res.x_fine[-1, 0:3], expected, atol=1e-6)
    # ground velocity = wind (world frame), yaw untouched
    psi = res.x_fine[-1, 3]
    c, s = math.cos(psi), math.sin(psi)
    vb = res.x_fine[-1, 4:7]
    v_world = np.array([c * vb[0] - s * vb[1], s * vb[0] + c * vb[1], vb[2]])
    np.testing.assert_allclose(v_world, wind, atol=1e-4)
    assert psi == pytest.approx(psi0)


def test_wind_hover_lbsc_steady_offset_downwind():
    """Backstepping without integral action under wind: the error dynamics are
    z1' = z2 - a1 z1, z2' = -z1 - a2 z2 - R d with R d = -S_ii w, so the steady position
    offset is p - p_r = -S_ii w / (1 + a1 a2) (downwind)."""
    model = paper_model(u_max=100.0)
    gains = LbscGains(1.0, 2.0)
    ctrl = LbscController(model, gains, horizon_steps=1)
    wind = np.array([0.4, -0.2, 0.1])
    ref = Trajectory(Hover((0.0, 0.0, 1.0)), YawFixed(0.3))
    x0 = np.array([0.0, 0.0, 1.0, 0.3, 0, 0, 0, 0])
    res = simulate(ctrl, ref, None, x0, 25.0, 0.05, wind=wind)
    expected = np.array([2.0, 2.0, 3.0]) * wind / (1.0 + 1.0 * 2.0)
    np.testing.assert_allclose(res.x[-1, 0:3] - np.array([0.0, 0.0, 1.0]), expected, atol=1e-3)
    assert res.x[-1, 3] == pytest.approx(0.3, abs=1e-6)


# ----------------------------------------------------------------------------- metrics


def test_metrics_on_a_straight_pass():
    """Steady flight at 1 m/s along +x at y = 0, z = 1 (v_b = u = [1, 0, 0, 0] is an
    equilibrium of v' = S v + F u since F = -S). Reference 0.5 m to the left, yaw 2 pi + 0.2."""
    model = paper_model()
    x0 = np.array([0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    ref = ConstantVelocityRef((0.0, 0.5, 1.0), (1.0, 0.0, 0.0), 2 * math.pi + 0.2)
    sphere = Obstacle((2.025, 0.7, 1.0), 0.3, 0.8)  # closest approach between control instants
    pole = Obstacle((3.0, -1.2, 5.0), 0.2, 0.5, shape="cylinder")
    ctrl = ConstantInput(model, [1.0, 0, 0, 0], fallback_steps=(4, 9))
    res = simulate(ctrl, ref, None, x0, 4.0, 0.05, obstacles=[sphere, pole])
    np.testing.assert_allclose(res.x_fine[-1, 0:3], [4.0, 0.0, 1.0], atol=1e-12)
    assert res.rmse_m == pytest.approx(0.5)
    assert res.max_err_m == pytest.approx(0.5)
    assert res.final_err_m == pytest.approx(0.5)
    assert res.yaw_rmse_rad == pytest.approx(0.2)
    clear = res.min_clearance_m
    assert clear[0] == pytest.approx(0.4, abs=1e-9)  # fine grid hits x = 2.025 exactly
    assert clear[1] == pytest.approx(1.0, abs=1e-9)  # cylinder: horizontal distance only
    # at the control instants alone the sphere's closest approach would be missed
    at_k = np.min(sphere.clearance(res.x[:, 0:3]))
    assert at_k > 0.4 + 1e-4
    assert res.fallbacks == 2
    assert res.u_max_violations == 0
    np.testing.assert_allclose(res.max_abs_u, [1.0, 0, 0, 0])
    assert res.solve_ms_median == pytest.approx(0.5)
    assert len(res.t) == 80 and res.x.shape == (80, 8) and res.x_fine.shape == (80 * 8 + 1, 8)
    m = res.metrics()
    assert set(m) >= {"rmse_m", "min_clearance_m", "u_max_violations", "diverged"}


def test_violation_count_and_divergence():
    model = paper_model()
    ref = Trajectory(Hover((0.0, 0.0, 1.0)), YawFixed(0.0))
    x0 = np.array([0.0, 0.0, 1.0, 0, 0, 0, 0, 0])
    over = {2: [0.0, 0.0, 0.0, 1.5], 5: [-1.2, 0.0, 1.2, 0.0]}
    res = simulate(ConstantInput(model, [1.0, 0, 0, 0], override=over), ref, None, x0, 4.0, 0.05,
                   diverge_m=2.0)
    assert res.u_max_violations == 2
    np.testing.assert_allclose(res.max_abs_u, [1.2, 0.0, 1.2, 1.5])
    assert res.diverged and "position error" in res.diverge_reason
    # stopped as soon as the error passed 2 m (about 2.5 s: the 1 m/s loop lags by 0.5 s)
    assert 2.0 < res.t[-1] + 0.05 < 3.0
    assert res.pos_err[-1] <= 2.0 + 0.06


def test_progress_callback_and_bad_input():
    model = paper_model()
    ref = Trajectory(Hover((0.0, 0.0, 1.0)), YawFixed(0.0))
    x0 = np.zeros(8)
    calls: list[tuple[int, int]] = []
    simulate(ConstantInput(model, np.zeros(4)), ref, None, x0, 0.5, 0.05,
             progress=lambda k, n: calls.append((k, n)))
    assert calls == [(k, 10) for k in range(1, 11)]
    with pytest.raises(ValueError, match="delta"):
        simulate(ConstantInput(model, np.zeros(4)), ref, None, x0, 1.0, 0.0)
    with pytest.raises(ValueError, match="x0"):
        simulate(ConstantInput(model, np.zeros(4)), ref, None, np.zeros(7), 1.0, 0.05)
    with pytest.raises(ValueError, match="wind"):
        simulate(ConstantInput(model, np.zeros(4)), ref, None, x0, 1.0, 0.05, wind=[1.0, 2.0])


# ----------------------------------------------------------------------------- gusts


def test_gusts_reproducible_with_seed():
    model = paper_model()
    ref = Trajectory(Circle((0.0, 0.0, 1.5), 2.0, 20.0), YawTangent())
    x0 = np.r_[ref.sample(0.0).eta, np.zeros(4)]
    gust = GustModel(sigma=(0.5, 0.5, 0.2), tau_s=0.8)

    def run(seed: int):
        ctrl = LbscController(model, horizon_steps=1)
        return simulate(ctrl, ref, None, x0, 5.0, 0.05, wind=[0.3, 0, 0], gust=gust, seed=seed)

    a, b, c = run(7), run(7), run(8)
    np.testing.assert_array_equal(a.wind_fine, b.wind_fine)
    np.testing.assert_array_equal(a.x_fine, b.x_fine)
    assert not np.allclose(a.wind_fine, c.wind_fine)
    assert not np.allclose(a.x, c.x)
    np.testing.assert_allclose(a.wind_fine[0], [0.3, 0.0, 0.0])  # gust starts at zero


def test_gust_process_statistics():
    """OU process: stationary std sigma, lag-one correlation exp(-dt/tau)."""
    dt, tau = 0.01, 0.5
    g = GustModel(sigma=(0.4, 0.2, 0.1), tau_s=tau).sample(200_000, dt, seed=3)
    tail = g[20_000:]
    np.testing.assert_allclose(tail.std(axis=0), [0.4, 0.2, 0.1], rtol=0.1)
    for axis in range(3):
        s = tail[:, axis]
        rho = np.corrcoef(s[:-1], s[1:])[0, 1]
        assert rho == pytest.approx(math.exp(-dt / tau), abs=2e-3)
        # correlation after one tau ~ 1/e
        lag = int(tau / dt)
        rho_tau = np.corrcoef(s[:-lag], s[lag:])[0, 1]
        assert rho_tau == pytest.approx(math.exp(-1.0), abs=0.08)
