"""Excitation inputs (gcs.identify.excitation): bounded, bounded in time, one axis at a time,
zero commanded displacement after every piece — checked on the paper's model integrated by
controller.model — and rich enough that the fit recovers a known model from it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.model import QuadModel, rk4_step
from gcs.identify.data import FlightData, InputSignal, Segment
from gcs.identify.excitation import build_excitation
from gcs.identify.fit import AxisFit, fit_flights

U_MAX = np.array([1.0, 0.8, 0.6, 1.2])


def test_bounds_duration_and_one_axis_at_a_time():
    e = build_excitation(U_MAX, amplitude=0.7)
    t = np.arange(-1.0, e.duration + 1.0, 0.002)
    u = e.sample(t)
    assert np.all(np.abs(u) <= 0.7 * U_MAX + 1e-12)
    assert np.all(u[(t < 0) | (t >= e.duration)] == 0.0)
    orbit = np.zeros(len(t), bool)
    for p in e.orbits():
        orbit |= (t >= p.t0) & (t < p.t1)
    assert np.all(np.count_nonzero(u[~orbit], axis=1) <= 1)
    assert np.all(np.count_nonzero(u[orbit], axis=1) == 2) and orbit.any()
    for t0, t1 in e.holds():
        assert np.all(e.sample(np.linspace(t0, t1 - 1e-6, 50)) == 0.0)
    # every axis reaches its bound in both directions
    for i in range(4):
        assert u[:, i].max() == pytest.approx(0.7 * U_MAX[i])
        assert u[:, i].min() == pytest.approx(-0.7 * U_MAX[i])
    assert e.duration < 145.0  # chirp_s 8 s here; the flight's plan uses 6 s
    with pytest.raises(ValueError, match="max_duration_s"):
        build_excitation(U_MAX, max_duration_s=30.0)
    with pytest.raises(ValueError, match="amplitude"):
        build_excitation(U_MAX, amplitude=1.5)
    with pytest.raises(ValueError, match="unknown"):
        build_excitation(U_MAX, axes=["q"])


def test_each_piece_returns_the_model_to_the_hover_point():
    """Fly the excitation open loop on the first-order model (no overshoot): at the end of every
    hold the vehicle is back where it started, and it never left g * peak_displacement (the
    zero-integral pieces; the orbit has its own test below)."""
    model = QuadModel.from_time_constants((0.5, 0.6, 0.35, 0.2), (1, 1, 1, 1), 1.0)
    e = build_excitation(model.u_max, amplitude=0.5, hold_s=2.5,
                         pieces=("doublet", "steps", "chirp"))
    dt = 0.004
    x = np.zeros(8)
    x[2] = 2.0
    x0 = x.copy()
    peak = e.peak_displacement()
    max_dev = np.zeros(4)
    hold_ends = sorted(t1 for _, t1 in e.holds())
    checked = 0
    t = 0.0
    while t < e.duration:
        x = rk4_step(x, e(t), dt, model)
        t += dt
        max_dev = np.maximum(max_dev, np.abs(x[:4] - x0[:4]))
        if checked < len(hold_ends) and t >= hold_ends[checked]:
            # back within 2 cm / 1 deg (exp(-2.5/0.6) of a piece's transient is left)
            assert np.all(np.abs(x[:3] - x0[:3]) < 0.02), (t, x[:3])
            assert abs(x[3] - x0[3]) < math.radians(1.0), (t, x[3])
            checked += 1
    assert checked == len(hold_ends)
    assert np.all(max_dev <= peak + 1e-3)
    assert np.all(peak < np.array([1.5, 1.5, 1.5, math.pi]))  # metres and radians


def test_fit_recovers_the_model_from_the_excitation():
    """Commands as a GCS would send them (20 Hz, sampled from u(t)); the exact first-order
    response sampled at 50 Hz; the fit is within 1 % on every axis."""
    tau = np.array([0.55, 0.45, 0.3, 0.22])
    gain = np.array([0.9, 1.05, 1.0, 0.95])
    e = build_excitation(U_MAX, amplitude=0.5)
    ts = np.arange(0.0, e.duration + 1.0, 0.05)
    inp = InputSignal(ts, e.sample(ts))
    h, every = 0.001, 20
    t_fine = np.arange(0.0, e.duration, h)
    ud = np.nan_to_num(inp.mean(t_fine, t_fine + h))
    a = np.exp(-h / tau)
    v = np.zeros(4)
    out = []
    for k in range(len(t_fine)):
        if k % every == 0:
            out.append(v.copy())
        v = a * v + (1 - a) * gain * ud[k]
    V = np.array(out)
    fd = FlightData("excitation", [Segment(np.arange(len(V)) * 0.02, V, inp)], len(ts))
    res = fit_flights([fd], ["x", "y", "z", "yaw"])
    for i, ax in enumerate(("x", "y", "z", "yaw")):
        r = res[ax]
        assert isinstance(r, AxisFit), r
        assert r.tau_s == pytest.approx(tau[i], rel=0.01)
        assert r.gain == pytest.approx(gain[i], rel=0.01)


# ------------------------------------------------- the low-frequency orbit and the steady gain


def test_orbit_is_bounded_closes_its_lap_and_fits_its_room():
    """The orbit: |u| within its amplitude and the yaw rate 2 pi / T_o <= u_max_yaw, its axis
    and yaw only; flown open loop on the paper's model (kinematics of controller.model) it
    stays within peak_distance = 2 A_o / r (+ nothing: the lags only shrink the circle) and
    ends within A_o (tau_x + tau_yaw) of the hover point; with 20 s laps and A_o = 0.3 m/s the
    planned distance is 0.3 / (2 pi / 20) * 2 = 1.91 m."""
    tau = (0.5, 0.6, 0.35, 0.2)
    model = QuadModel.from_time_constants(tau, (1, 1, 1, 1), 1.0)
    for ax in (0, 1):
        e = build_excitation(U_MAX, axes=["x", "y"][ax:ax + 1], pieces=["orbit"],
                             orbit_amplitude=0.3, orbit_s=20.0, hold_s=3.0)
        (orb,) = e.orbits()
        assert orb.axis == ax and orb.t1 - orb.t0 == pytest.approx(20.0)
        t = np.arange(-1.0, e.duration + 1.0, 0.002)
        u = e.sample(t)
        inside = (t >= orb.t0) & (t < orb.t1)
        assert np.all(u[inside, ax] == pytest.approx(0.3 * U_MAX[ax]))
        assert np.all(u[inside, 3] == pytest.approx(2 * math.pi / 20.0))
        assert np.all(u[~inside] == 0.0)
        assert np.all(np.delete(u, [ax, 3], axis=1) == 0.0)
        radius = 0.3 * U_MAX[ax] / (2 * math.pi / 20.0)
        assert e.peak_distance() == pytest.approx(2 * radius, rel=1e-3)
        x = np.zeros(8)
        x[2] = 2.0
        dist, dt, tt = 0.0, 0.004, 0.0
        while tt < e.duration:
            x = rk4_step(x, e(tt), dt, model)
            tt += dt
            dist = max(dist, math.hypot(x[0], x[1]))
        assert dist <= e.peak_distance() + 1e-3
        assert dist > 0.9 * e.peak_distance()  # it did fly the circle
        assert math.hypot(x[0], x[1]) < 0.3 * U_MAX[ax] * (tau[ax] + tau[3]), x[:2]
    with pytest.raises(ValueError, match="yaw rate"):
        build_excitation(U_MAX, orbit_s=2.0)  # 3.1 rad/s > u_max_yaw 1.2
    with pytest.raises(ValueError, match="nothing to fly"):
        build_excitation(U_MAX, axes=["z"], pieces=["orbit"])
    with pytest.raises(ValueError, match="orbit_amplitude"):
        build_excitation(U_MAX, orbit_amplitude=1.5)


def test_plan_sizes_the_orbit_to_the_room_and_drops_it_without_room():
    """The bundled circle (tracking limit 3 m: 2.4 m of room) gets orbits whose planned
    diameter x EXCURSION_FACTOR fills the room; the paper mission (1.5 m: 1.2 m) has no room
    for an orbit of >= MIN_AMPLITUDE x u_max at 20 s laps, so it is left out."""
    from pathlib import Path

    from gcs.engine.excitation import EXCURSION_FACTOR, MIN_AMPLITUDE, plan_excitation
    from gcs.mission import load_mission

    root = Path(__file__).resolve().parents[2] / "missions"
    circle = load_mission(root / "circle.toml")
    plan = plan_excitation(circle, [0.0, 0.0, 1.5, 0.3])
    assert plan.orbit_amplitude >= MIN_AMPLITUDE and len(plan.excitation.orbits()) == 2
    diameter = 2 * plan.orbit_amplitude * 1.0 / (2 * math.pi / 20.0)
    assert diameter * EXCURSION_FACTOR == pytest.approx(0.8 * 3.0, rel=1e-6)
    assert plan.excursion[0] >= diameter * EXCURSION_FACTOR - 1e-2
    assert plan.excitation.duration < 135.0
    paper = load_mission(root / "paper_obstacle.toml")
    plan = plan_excitation(paper, [0.0, 0.0, 1.5, 0.0])
    assert plan.orbit_amplitude == 0.0 and not plan.excitation.orbits()


def _two_mode(e, fast: np.ndarray, tau_f: np.ndarray, tau_s: np.ndarray,  # noqa: ANN001
              delay: float) -> FlightData:
    """v = u(t - delay) through fast/(tau_f s + 1) + (1 - fast)/(tau_s s + 1) per axis (DC
    gain 1), integrated exactly for the piecewise-constant 20 Hz commands, sampled at 50 Hz."""
    ts = np.arange(0.0, e.duration + 1.0, 0.05)
    inp = InputSignal(ts, e.sample(ts))
    h, every = 0.001, 20
    t_fine = np.arange(0.0, e.duration, h)
    ud = np.nan_to_num(inp.mean(t_fine - delay, t_fine - delay + h))
    af, as_ = np.exp(-h / tau_f), np.exp(-h / tau_s)
    vf, vs = np.zeros(4), np.zeros(4)
    out = []
    for k in range(len(t_fine)):
        if k % every == 0:
            out.append(vf + vs)
        vf = af * vf + (1 - af) * fast * ud[k]
        vs = as_ * vs + (1 - as_) * (1 - fast) * ud[k]
    V = np.array(out)
    return FlightData("two-mode", [Segment(np.arange(len(V)) * 0.02, V, inp)], len(ts))


def test_fit_takes_the_low_frequency_gain_from_the_orbits():
    """A two-time-constant plant like PX4's (57 % in a 0.2 s mode, the rest in a 5 s creep,
    DC gain 1, 0.1 s delay). Without orbits the fit's gain is the fast mode's (< 0.8); with
    them the reported gain is within 4 % of the low-frequency gain 1 on x and y (the window
    [10, 20] s of a 5 s creep averages 1 - 0.43 * 0.059 = 0.975: the stated bias), while tau
    and the delay stay the fast pieces' (gain_dynamic < 0.8 both times). z and yaw, which get
    no orbit (yaw: its steady rate in the orbits), keep or gain what they see."""
    fast = np.array([0.57, 0.57, 0.57, 1.0])
    tau_f = np.array([0.2, 0.2, 0.2, 0.1])
    tau_s = np.array([5.0, 5.0, 5.0, 1.0])
    with_orbit = build_excitation(U_MAX, amplitude=0.5, orbit_amplitude=0.2, chirp_s=6.0)
    without = build_excitation(U_MAX, amplitude=0.5, chirp_s=6.0,
                               pieces=("doublet", "steps", "chirp"))
    r_with = fit_flights([_two_mode(with_orbit, fast, tau_f, tau_s, 0.1)],
                         ["x", "y", "z", "yaw"], fit_delay=True)
    r_without = fit_flights([_two_mode(without, fast, tau_f, tau_s, 0.1)],
                            ["x", "y", "z", "yaw"], fit_delay=True)
    for ax in ("x", "y"):
        a, b = r_with[ax], r_without[ax]
        assert isinstance(a, AxisFit) and isinstance(b, AxisFit), (a, b)
        assert b.steady_s == 0.0 and b.gain == b.gain_dynamic < 0.8, b
        assert a.steady_s == pytest.approx(10.0, abs=0.1), a
        assert a.gain == pytest.approx(1.0, abs=0.04), a
        assert a.gain > 0.975 - 0.01, a  # not above the stated bias by chance: it is the bias
        # the first-order dynamic part cannot hold the creep's discharge after the orbit: its
        # delay is the plant's 0.1 s only roughly (0.088 s here, 0.094 s with the orbits last)
        assert a.gain_dynamic < 0.8 and a.tau_s < 0.6 and 0.05 < a.delay_s < 0.3, a
    z = r_with["z"]
    assert isinstance(z, AxisFit) and z.steady_s == 0.0 and z.gain == z.gain_dynamic
    yaw = r_with["yaw"]  # first order with delay: every estimate is the truth
    assert isinstance(yaw, AxisFit) and yaw.steady_s > 0
    assert yaw.gain == pytest.approx(1.0, abs=0.01) and yaw.tau_s == pytest.approx(0.1, rel=0.05)
