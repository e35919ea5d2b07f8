"""The wind observer (controller.disturbance) on a plant integrated by RK4 with the wind model of
controller.simulate (v_b' = S (v_b - R' w4) + F u): convergence within its time constant under
telemetry noise, with dropped samples, robustness to garbage; and (after the merge with the
NMPC's wind_enu parameter) the closed loop of controller.simulate with the estimate on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.disturbance import DisturbanceObserver, expm
from controller.lbsc import LbscController
from controller.model import QuadModel, rk4_step
from controller.reference import Reference
from controller.simulate import simulate, wind_acceleration
from controller.trajectories import Circle, Trajectory, YawTangent

MODEL = QuadModel.from_time_constants((0.5, 0.5, 1 / 3, 0.2), (1, 1, 1, 1), 1.0)
WIND = np.array([0.5, 0.3, 0.1])


def fly(obs: DisturbanceObserver, duration: float, wind, noise: float = 0.0,
        drop: float = 0.0, seed: int = 0, dt_tel: float = 0.02):
    """Plant under a varying input and yaw, telemetry every dt_tel (some dropped), observer fed
    with the input held since its previous sample. Returns (times, estimates, true winds)."""
    rng = np.random.default_rng(seed)
    h = 0.004
    x = np.zeros(8)
    x[2] = 2.0
    ts, ests, trues = [], [], []
    u_hist: list[np.ndarray] = []
    t = 0.0
    next_tel = 0.0
    u = np.zeros(4)
    while t < duration:
        if int(t / 0.5) != int((t - h) / 0.5) or t == 0.0:  # new command every 0.5 s
            u = rng.uniform(-0.6, 0.6, 4)
        w = wind(t)
        if t >= next_tel - 1e-9:
            next_tel += dt_tel
            if rng.random() >= drop:
                meas = x.copy()
                meas[4:8] += rng.normal(0.0, noise, 4) if noise else 0.0
                # the input applied since the last sample: constant by construction? No: it
                # may change within; feed the mean (what a controller knows it sent)
                u_mean = np.mean(u_hist, axis=0) if u_hist else u
                ests.append(obs.update(t, meas, u_mean))
                ts.append(t)
                trues.append(np.asarray(w, float))
                u_hist = []
        d = wind_acceleration(x, w, MODEL)
        x = rk4_step(x, u, h, MODEL, 1, d)
        u_hist.append(u.copy())
        t += h
    return np.array(ts), np.array(ests), np.array(trues)


def test_converges_within_its_time_constant_under_noise():
    T = 1.5
    obs = DisturbanceObserver(MODEL, time_constant_s=T)
    ts, est, true = fly(obs, 12.0, lambda t: WIND, noise=0.02, seed=1)
    err = np.linalg.norm(est - true, axis=1)
    e0 = float(np.linalg.norm(WIND))
    at_T = err[np.argmin(np.abs(ts - T))]
    # exp(-1) = 0.37 of the initial error after one time constant (+ noise, input jumps)
    assert 0.2 * e0 < at_T < 0.5 * e0
    late = err[ts > 5 * T]
    assert np.max(late) < 0.08 and np.mean(late) < 0.04


def test_dropped_samples_and_slow_rate_change_nothing_in_the_time_constant():
    T = 1.5
    for drop, dt_tel in ((0.4, 0.02), (0.0, 0.1)):
        obs = DisturbanceObserver(MODEL, time_constant_s=T)
        ts, est, true = fly(obs, 10.0, lambda t: WIND, drop=drop, dt_tel=dt_tel, seed=2)
        err = np.linalg.norm(est - true, axis=1)
        e0 = float(np.linalg.norm(WIND))
        at_T = err[np.argmin(np.abs(ts - T))]
        assert 0.25 * e0 < at_T < 0.5 * e0, (drop, dt_tel, at_T / e0)
        assert np.max(err[ts > 5 * T]) < 0.03


def test_tracks_a_slowly_varying_wind_with_lag_about_t():
    T = 1.0
    obs = DisturbanceObserver(MODEL, time_constant_s=T)
    period = 40.0

    def wind(t: float) -> np.ndarray:
        return np.array([0.8 * math.sin(2 * math.pi * t / period), 0.0, 0.0])

    ts, est, true = fly(obs, 40.0, wind, seed=3)
    late = ts > 5.0
    # first-order lag of T at omega: amplitude error ~ omega T * amplitude
    omega = 2 * math.pi / period
    assert np.max(np.abs(est[late, 0] - true[late, 0])) < 1.5 * omega * T * 0.8 + 0.03


def test_garbage_never_gives_non_finite_or_unbounded_output():
    obs = DisturbanceObserver(MODEL, w_max=3.0)
    x = np.zeros(8)
    obs.update(0.0, x, np.zeros(4))
    bad = [
        (0.02, np.full(8, np.nan), np.zeros(4)),
        (math.nan, x, np.zeros(4)),
        (0.01, x, np.full(4, np.inf)),
        (-1.0, x, np.zeros(4)),  # time going backwards
        (0.0100001, x, np.zeros(4)),  # dt below min_dt
        (5.0, x, np.zeros(4)),  # a telemetry gap: restarts the prediction
    ]
    for t, xb, ub in bad:
        w = obs.update(t, xb, ub)
        assert np.all(np.isfinite(w)) and np.linalg.norm(w) <= 3.0 + 1e-12
    # huge outliers, repeatedly: bounded by w_max, finite
    rng = np.random.default_rng(0)
    for k in range(500):
        xo = np.zeros(8)
        xo[4:8] = rng.normal(0, 1e6, 4)
        w = obs.update(5.0 + 0.02 * (k + 1), xo, np.zeros(4))
        assert np.all(np.isfinite(w)) and np.linalg.norm(w) <= 3.0 + 1e-12
    # one outlier moves a converged estimate by at most innovation_max * (1 - exp(-dt/T))
    obs = DisturbanceObserver(MODEL, time_constant_s=1.5, innovation_max=2.0)
    obs.update(0.0, np.zeros(8), np.zeros(4))
    xo = np.zeros(8)
    xo[4] = 1e3
    w = obs.update(0.02, xo, np.zeros(4))
    assert np.linalg.norm(w) <= 2.0 * (1 - math.exp(-0.02 / 1.5)) + 1e-12
    with pytest.raises(ValueError, match="time_constant_s"):
        DisturbanceObserver(MODEL, time_constant_s=0.0)


class _WindAwareLbsc(LbscController):
    """Test controller: saturated h(x) computed for the air-relative loop. Under
    v' = S(v - R'w4) + F u, the input u + F^-1 (-S) R' w4 ... cancels the wind exactly:
    S(v - R'w4) + F u + S R' w4 = S v + F u."""

    def step(self, x, t, reference, wind_enu=None):  # type: ignore[override]
        rec = super().step(x, t, reference)
        if wind_enu is not None:
            from controller.model import rotation

            w4 = np.array([wind_enu[0], wind_enu[1], wind_enu[2], 0.0])
            comp = np.linalg.solve(self.model.F, self.model.S @ (rotation(float(x[3])).T @ w4))
            rec.u = np.clip(rec.u + comp, -self.model.u_max, self.model.u_max)
        return rec


def _circle() -> Reference:
    return Trajectory(Circle((0.0, 0.0, 1.5), 2.0, 20.0), YawTangent())


def test_simulate_with_disturbance_estimate_removes_steady_wind_error():
    """The simulate.py wiring, closed loop, with a controller that uses wind_enu."""
    ref = _circle()
    x0 = ref.sample(0.0).state.copy()
    ctrl = _WindAwareLbsc(MODEL)
    off = simulate(ctrl, ref, None, x0, 40.0, 0.05, wind=(0.5, 0.3, 0.0))
    on = simulate(ctrl, ref, None, x0, 40.0, 0.05, wind=(0.5, 0.3, 0.0),
                  disturbance_estimate=True)
    late = slice(int(20 / 0.05), None)
    e_off = float(np.sqrt(np.mean(off.pos_err[late] ** 2)))
    e_on = float(np.sqrt(np.mean(on.pos_err[late] ** 2)))
    assert e_on < 0.5 * e_off, (e_on, e_off)
    w = on.extra["wind_estimate"]
    assert np.allclose(w[-1], [0.5, 0.3, 0.0], atol=0.03)


def test_simulate_refuses_the_estimate_for_a_controller_without_wind_enu():
    ref = _circle()
    x0 = ref.sample(0.0).state.copy()
    class CalmLbsc:  # a controller whose step() has no wind_enu (LbscController now has it)
        model = MODEL

        def __init__(self) -> None:
            self._c = LbscController(MODEL)

        def step(self, x, t, reference):  # noqa: ANN001, ANN201
            return self._c.step(x, t, reference)

    with pytest.raises(ValueError, match="wind_enu"):
        simulate(CalmLbsc(), ref, None, x0, 1.0, 0.05, disturbance_estimate=True)


WIND = (0.5, 0.3, 0.0)


def _required_air_speed(ref: Reference, t: np.ndarray) -> np.ndarray:
    """|p_ref_dot - w| (m/s): the air-relative speed the vehicle needs to follow the circle
    in the wind; with tangent yaw it is all body-forward command (gain 1)."""
    v = np.array([ref.sample(float(ti)).eta_dot[0:3] for ti in t])
    return np.linalg.norm(v - np.asarray(WIND), axis=1)


@pytest.mark.slow
def test_nmpc_circle_steady_wind_error_halves_with_the_estimate():
    """Issue item 5: the circle under a steady (0.5, 0.3, 0) m/s wind loses more than half of
    its tracking error with the disturbance estimate on, on a vehicle with the authority to
    fly it: on the upwind leg the circle (0.63 m/s) needs 1.21 m/s of air speed, so the test
    vehicle has u_max = 1.5 m/s (the next test covers u_max = 1)."""
    from controller.nmpc import NmpcConfig, NmpcController

    model = QuadModel.from_time_constants((0.5, 0.5, 1 / 3, 0.2), (1, 1, 1, 1), 1.5)
    ref = _circle()
    x0 = ref.sample(0.0).state.copy()
    ctrl = NmpcController(model, NmpcConfig())
    off = simulate(ctrl, ref, None, x0, 30.0, 0.05, wind=WIND)
    on = simulate(ctrl, ref, None, x0, 30.0, 0.05, disturbance_estimate=True, wind=WIND)
    assert _required_air_speed(ref, off.t).max() < 1.5
    late = slice(int(5 / 0.05), None)  # the estimate's own settling: 3 T = 4.5 s
    e_off = float(np.sqrt(np.mean(off.pos_err[late] ** 2)))
    e_on = float(np.sqrt(np.mean(on.pos_err[late] ** 2)))
    assert e_on < 0.5 * e_off, (e_on, e_off)
    assert e_on < 0.02 and e_off > 0.04, (e_on, e_off)  # a steady error, and none left


@pytest.mark.slow
def test_nmpc_circle_wind_beyond_u_max_estimate_removes_only_the_steady_part():
    """With u_max = 1 m/s the upwind leg needs more air speed than the input bound allows
    (1.21 m/s): there the error is the bound's, whatever the model knows. Away from that leg
    (and 3 s of recovery after it) the estimate removes more than half the steady error, and
    the whole run is not worse with it."""
    from controller.nmpc import NmpcConfig, NmpcController

    ref = _circle()
    x0 = ref.sample(0.0).state.copy()
    ctrl = NmpcController(MODEL, NmpcConfig())
    off = simulate(ctrl, ref, None, x0, 30.0, 0.05, wind=WIND)
    on = simulate(ctrl, ref, None, x0, 30.0, 0.05, disturbance_estimate=True, wind=WIND)
    need = _required_air_speed(ref, off.t)
    sat = need > 1.0
    assert sat.any()
    free = np.ones_like(sat)
    for k in np.flatnonzero(sat):
        free[k: k + int(3.0 / 0.05) + 1] = False
    free &= ~sat & (off.t >= 5.0)
    assert free.sum() > 100
    rms = lambda e, m: float(np.sqrt(np.mean(e[m] ** 2)))  # noqa: E731
    assert rms(on.pos_err, free) < 0.5 * rms(off.pos_err, free)
    allm = off.t >= 5.0
    assert rms(on.pos_err, allm) <= rms(off.pos_err, allm)


@pytest.mark.parametrize("seed", range(6))
def test_expm_matches_scipy(seed: int) -> None:
    """The observer's own matrix exponential equals SciPy's, for the 4x4 S dt it sees (stiff
    and slow loops, full coupling, long telemetry gaps) and for zero."""
    from scipy.linalg import expm as scipy_expm

    rng = np.random.default_rng(seed)
    for scale in (1e-3, 0.05, 1.0, 8.0):
        a = rng.normal(size=(4, 4)) * scale - np.eye(4) * scale
        np.testing.assert_allclose(expm(a), scipy_expm(a), rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(expm(np.zeros((4, 4))), np.eye(4))


def test_the_kept_transition_gives_the_same_estimate_as_computing_it_anew():
    """The observer keeps expm(S dt) for the last dt (a steady telemetry rate reuses it): the
    estimate is the same, to the last bit, as with the transition computed at every update,
    through changes of dt (a dropped sample) and back."""
    rng = np.random.default_rng(3)
    kept, fresh = DisturbanceObserver(MODEL), DisturbanceObserver(MODEL)
    t = 0.0
    for k in range(200):
        t += 0.1 if k % 37 == 0 else 0.05  # a dropped sample now and then
        x, u = rng.normal(size=8), rng.normal(size=4)
        fresh._phi_cache = None
        np.testing.assert_array_equal(kept.update(t, x, u), fresh.update(t, x, u))
    assert kept._phi_cache is not None and kept._phi_cache[0] == pytest.approx(0.05)
