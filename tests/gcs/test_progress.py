"""Reference timing (gcs.engine.progress): the start ramp, the progress governor and the
governed reference, checked against calculus and the model's steady state, without sockets."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller.model import QuadModel, rotation
from controller.obstacles import Obstacle
from controller.reference import Reference, RefSample
from gcs.engine.progress import (
    GovernedReference,
    ProgressGovernor,
    behind_m,
    error_rate,
    flyable_rate,
    ramp,
    ramp_integral,
    ramp_rate,
)
from gcs.mission import MissionError, TimingSpec, parse_mission

MISSION = """
name = "t"
[trajectory]
type = "circle"
center = [-2.0, 0.0, 1.5]
radius = 2.0
period = 20.0
yaw = { mode = "tangent" }
[safety]
max_tracking_error = 1.5
[plan]
laps = 1
"""

TIMING = TimingSpec(start_ramp_s=2.0, governor=True, error_start_m=0.15, error_full_m=0.75,
                    min_rate=0.2, slew_per_s=1.0, measure="lag")


def circle() -> Reference:
    """The bundled circle's reference (2 m radius, 20 s lap, 0.63 m/s), tangent yaw."""
    return parse_mission(MISSION).reference


# ------------------------------------------------------------------ the start ramp
def test_ramp_is_c1_reaches_one_and_integrates_to_half_its_length() -> None:
    T = 2.0
    tau = np.linspace(-0.5, 3.0, 3501)
    r, dr, ir = ramp(tau, T), ramp_rate(tau, T), ramp_integral(tau, T)
    assert r[0] == 0.0 and ramp(T, T) == 1.0 and float(ramp(5.0, T)) == 1.0
    assert float(ramp_rate(0.0, T)) == 0.0 and float(ramp_rate(T, T)) == 0.0  # C1 at both ends
    h = tau[1] - tau[0]
    # derivative and integral consistent with the rate (central differences)
    np.testing.assert_allclose(np.gradient(r, h)[1:-1], dr[1:-1], atol=5e-3)
    np.testing.assert_allclose(np.gradient(ir, h)[1:-1], r[1:-1], atol=2e-3)
    assert np.all(np.diff(r) >= 0.0)
    # over the ramp the clock gains T/2 less than t
    assert float(ramp_integral(T, T)) == pytest.approx(T / 2)
    assert float(ramp_integral(3.0, T)) == pytest.approx(3.0 - T / 2)
    # T = 0: no ramp
    assert float(ramp(0.0, 0.0)) == 1.0 and float(ramp_integral(1.5, 0.0)) == 1.5


def test_governed_reference_has_exact_derivatives_and_no_velocity_step() -> None:
    base = circle()
    ref = GovernedReference(base, t0=0.0, s0=0.0, g=0.8, t_ramp=0.0, ramp_s=2.0)
    h = 1e-4
    ts = np.arange(0.0, 4.0, 0.01) + h
    b, bp, bm = ref.sample_many(ts), ref.sample_many(ts + h), ref.sample_many(ts - h)
    np.testing.assert_allclose((bp.eta - bm.eta) / (2 * h), b.eta_dot, atol=1e-6)
    np.testing.assert_allclose((bp.eta_dot - bm.eta_dot) / (2 * h), b.eta_ddot, atol=1e-5)
    start = ref.sample(0.0)
    np.testing.assert_allclose(start.eta_dot, 0.0, atol=1e-12)  # starts from rest
    np.testing.assert_allclose(start.eta_ddot, 0.0, atol=1e-12)  # and without a jerk step
    np.testing.assert_allclose(start.eta, base.sample(0.0).eta)
    # after the ramp: the base reference at s = 0.8 (t - 1), velocity scaled by 0.8
    late = ref.sample(3.0)
    s = 0.8 * (3.0 - 1.0)
    np.testing.assert_allclose(late.eta, base.sample(s).eta, atol=1e-12)
    np.testing.assert_allclose(late.eta_dot, 0.8 * base.sample(s).eta_dot, atol=1e-12)


# ------------------------------------------------------------------ the governor
def test_error_rate_is_monotone_and_bounded() -> None:
    es = np.linspace(0.0, 3.0, 301)
    g = np.array([error_rate(float(e), TIMING) for e in es])
    assert np.all(np.diff(g) <= 0.0)
    assert g.max() == 1.0 and g.min() == pytest.approx(TIMING.min_rate)
    assert error_rate(0.15, TIMING) == 1.0 and error_rate(0.75, TIMING) == pytest.approx(0.2)
    assert error_rate(0.45, TIMING) == pytest.approx(0.6)  # linear in between


def test_rate_stays_in_bounds_and_is_slew_limited() -> None:
    gov = ProgressGovernor(TIMING)
    rng = np.random.default_rng(3)
    dt, t, prev = 0.05, 0.0, 1.0
    for _ in range(2000):
        t += dt
        gov.advance(t)
        g = gov.update(float(rng.uniform(0.0, 2.0)))  # an error jumping at random
        assert TIMING.min_rate <= g <= 1.0
        assert abs(g - prev) <= TIMING.slew_per_s * dt + 1e-12  # no chattering
        prev = g
        if t > TIMING.start_ramp_s:
            assert TIMING.min_rate - 1e-12 <= gov.rate <= 1.0


def test_clock_integrates_the_rate_exactly() -> None:
    gov = ProgressGovernor(TIMING)
    gov.advance(0.0)
    gov.update(0.0)
    gov.advance(3.0)  # g = 1 held: s = 3 - T/2
    assert gov.s == pytest.approx(2.0) and gov.time_lost_s == pytest.approx(1.0)
    gov.update(10.0)  # far behind: g falls by slew * dt = 1 * 3 s -> floored at r_min
    assert gov.g == pytest.approx(TIMING.min_rate)
    gov.advance(5.0)
    assert gov.s == pytest.approx(2.0 + 0.2 * 2.0)
    # off: only the ramp
    off = ProgressGovernor(dataclasses.replace(TIMING, governor=False))
    off.advance(1.0)
    assert off.update(10.0) == 1.0 and off.rate == pytest.approx(float(ramp(1.0, 2.0)))


def test_a_vehicle_that_never_moves_reaches_the_abort_limit_in_bounded_time() -> None:
    base, limit = circle(), 1.5
    p0 = base.sample(0.0).eta[0:3].copy()  # the vehicle hovers at the start forever
    for measure in ("lag", "error"):
        gov = ProgressGovernor(dataclasses.replace(TIMING, measure=measure))
        dt, t, err = 0.05, 0.0, 0.0
        while err < limit and t < 600.0:
            s = gov.advance(t)
            r = base.sample(s)
            err = float(np.linalg.norm(r.eta[0:3] - p0))
            gov.update(behind_m(r, p0, measure))
            t += dt
        # chord 1.5 m of a 2 m circle at s* (0.63 m/s of reference): reached at r_min at the
        # latest after the ramp and the slew from 1 to r_min
        s_star = 2 * np.arcsin(limit / (2 * 2.0)) / (2 * np.pi / 20.0)
        bound = TIMING.start_ramp_s + (1 - 0.2) / TIMING.slew_per_s + s_star / TIMING.min_rate
        assert err >= limit, measure
        assert t <= bound, (measure, t, bound)


def test_lag_is_the_along_path_part_of_the_error() -> None:
    r = RefSample(0.0, np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.5, 0.0, 0.0, 0.0]),
                  np.zeros(4))
    assert behind_m(r, np.array([0.0, 2.0, 0.0]), "lag") == pytest.approx(1.0)
    assert behind_m(r, np.array([2.0, 0.0, 0.0]), "lag") == 0.0  # ahead: no waiting
    assert behind_m(r, np.array([0.0, 2.0, 0.0]), "error") == pytest.approx(np.sqrt(5.0))
    still = RefSample(0.0, r.eta, np.zeros(4), np.zeros(4))
    assert behind_m(still, np.array([0.0, 2.0, 0.0]), "lag") == 0.0


def test_no_waiting_while_the_reference_runs_into_an_obstacle() -> None:
    ob = Obstacle(center=(-2.0, 2.0, 1.5), radius=0.3, safety_radius=0.8)
    gov = ProgressGovernor(TIMING, obstacles=[ob])
    into = RefSample(0.0, np.array([-1.2, 1.9, 1.5, 0.0]), np.array([-0.6, 0.05, 0.0, 0.0]),
                     np.zeros(4))
    out = RefSample(0.0, np.array([-2.8, 1.9, 1.5, 0.0]), np.array([-0.6, -0.05, 0.0, 0.0]),
                    np.zeros(4))
    far = RefSample(0.0, np.array([0.0, 0.0, 1.5, 0.0]), np.array([-0.6, 0.0, 0.0, 0.0]),
                    np.zeros(4))
    assert gov.entering_obstacle(into) and not gov.entering_obstacle(out)
    assert not gov.entering_obstacle(far)
    gov.advance(5.0)
    gov.update(0.0)
    gov.advance(10.0)
    assert gov.update(1.0, into) == 1.0  # behind, but held off on purpose
    gov.advance(15.0)
    assert gov.update(1.0, out) == pytest.approx(TIMING.min_rate)  # leaving: wait


def test_restart_ramp_after_a_pause() -> None:
    gov = ProgressGovernor(TIMING)
    gov.advance(5.0)
    assert gov.rate == 1.0
    gov.restart_ramp()
    assert gov.rate == 0.0
    s = gov.s
    gov.advance(7.0)
    assert gov.rate == 1.0 and gov.s == pytest.approx(s + 1.0)


# ------------------------------------------------------------------ what the model can fly
def steady_body_velocity(model: QuadModel, u: np.ndarray, wind: np.ndarray, psi: float
                         ) -> np.ndarray:
    """The body velocity the model settles to under a constant input in a steady wind, by
    integrating v_b_dot = S (v_b - R' w) + F u (yaw held)."""
    w_b = rotation(psi).T @ np.array([*wind, 0.0])
    v = np.zeros(4)
    for _ in range(4000):
        v = v + 0.005 * (model.S @ (v - w_b) + model.F @ u)
    return v


def test_flyable_rate_is_what_the_model_flies_within_u_max() -> None:
    model = QuadModel.from_time_constants([0.5, 0.5, 0.333, 0.2], [0.9, 1.0, 1.0, 1.0],
                                          u_max=[1.0, 1.0, 1.0, 1.0])
    ref = circle()
    wind = np.array([0.5, 0.3, 0.0])
    for t in np.linspace(0.0, 20.0, 41):
        smp = ref.sample(float(t))
        psi = float(np.arctan2(smp.eta_dot[1], smp.eta_dot[0]))
        smp = RefSample(smp.t, np.array([*smp.eta[0:3], psi]), smp.eta_dot, smp.eta_ddot)
        g = flyable_rate(model, smp, wind, margin=1.0)
        v_want = g * (rotation(psi).T @ smp.eta_dot)
        # the input that holds that velocity, clipped to the box, makes the model fly it
        u = -np.linalg.solve(model.F, model.S @ (v_want - rotation(psi).T @ [*wind, 0.0]))
        assert np.all(np.abs(u) <= model.u_max + 1e-9)
        v = steady_body_velocity(model, np.clip(u, -model.u_max, model.u_max), wind, psi)
        np.testing.assert_allclose(v, v_want, atol=1e-6)
        if g < 1.0:  # limited by an axis: a little faster needs more than u_max
            u2 = -np.linalg.solve(model.F, model.S @ (1.02 * v_want
                                                      - rotation(psi).T @ [*wind, 0.0]))
            assert np.any(np.abs(u2) > model.u_max)
    # calm: the 0.63 m/s circle is flyable at full rate
    assert flyable_rate(model, ref.sample(3.0), None) == 1.0



# ------------------------------------------------------------------ mission keys
def test_plan_keys_defaults_and_validation() -> None:
    tm = parse_mission(MISSION).plan.timing
    assert tm.governor and tm.start_ramp_s == 2.0 and tm.measure == "lag"
    assert tm.error_start_m == pytest.approx(0.15) and tm.error_full_m == pytest.approx(0.75)
    tm = parse_mission(MISSION + "governor = false\nstart_ramp_s = 0\n").plan.timing
    assert not tm.governor and tm.start_ramp_s == 0.0
    for bad, key in (
        ("governor_min_rate = 0", "plan.governor_min_rate"),
        ("governor_error_start = 0.5\ngovernor_error_full = 0.4", "plan"),
        ("start_ramp_s = -1", "plan.start_ramp_s"),
        ("governor_measure = \"speed\"", "plan.governor_measure"),
    ):
        with pytest.raises(MissionError) as ei:
            parse_mission(MISSION + bad + "\n", "m.toml")
        msg = str(ei.value)
        assert msg.startswith("m.toml: " + key) and "\n" not in msg
