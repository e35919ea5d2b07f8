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
    assert np.all(np.count_nonzero(u, axis=1) <= 1)
    for t0, t1 in e.holds():
        assert np.all(e.sample(np.linspace(t0, t1 - 1e-6, 50)) == 0.0)
    # every axis reaches its bound in both directions
    for i in range(4):
        assert u[:, i].max() == pytest.approx(0.7 * U_MAX[i])
        assert u[:, i].min() == pytest.approx(-0.7 * U_MAX[i])
    assert e.duration < 120.0
    with pytest.raises(ValueError, match="max_duration_s"):
        build_excitation(U_MAX, max_duration_s=30.0)
    with pytest.raises(ValueError, match="amplitude"):
        build_excitation(U_MAX, amplitude=1.5)
    with pytest.raises(ValueError, match="unknown"):
        build_excitation(U_MAX, axes=["q"])


def test_each_piece_returns_the_model_to_the_hover_point():
    """Fly the excitation open loop on the first-order model (no overshoot): at the end of every
    hold the vehicle is back where it started, and it never left g * peak_displacement."""
    model = QuadModel.from_time_constants((0.5, 0.6, 0.35, 0.2), (1, 1, 1, 1), 1.0)
    e = build_excitation(model.u_max, amplitude=0.5, hold_s=2.5)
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
