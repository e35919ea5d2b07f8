"""Delay compensation (controller.delay) against the model: a plant that applies every command
d seconds late, integrated on a fine grid, and the prediction from a measurement must land on
the plant's true state d seconds later."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.delay import DelayCompensator, InputHistory
from controller.model import QuadModel, rk4_step
from controller.simulate import wind_acceleration

MODEL = QuadModel.from_time_constants((0.5, 0.6, 0.35, 0.2), (0.9, 1.0, 1.1, 1.0), 1.0)
H_MS = 1  # truth step (ms)


def delayed_plant(delay_ms: int, sp_ms: int, duration_ms: int, seed: int,
                  wind: np.ndarray | None = None):
    """Integer-ms clock; a command every sp_ms, applied delay_ms later. Returns the sent
    commands [(t_s, u)] and the true states at every ms (n, 8)."""
    rng = np.random.default_rng(seed)
    sent = [(k * sp_ms / 1000.0, rng.uniform(-1, 1, 4)) for k in range(duration_ms // sp_ms)]
    x = np.zeros(8)
    x[2] = 2.0
    xs = [x]
    for k in range(duration_ms):
        t_applied = k - delay_ms  # ms: the command in force at the vehicle was sent then
        i = t_applied // sp_ms if t_applied >= 0 else -1
        u = sent[i][1] if 0 <= i < len(sent) else np.zeros(4)
        acc = wind_acceleration(x, wind, MODEL) if wind is not None else None
        x = rk4_step(x, u, H_MS / 1000.0, MODEL, 1, acc)
        xs.append(x)
    return sent, np.array(xs)


@pytest.mark.parametrize("delay_ms", [0, 60, 130, 250])
def test_prediction_lands_on_the_delayed_plants_state(delay_ms):
    sp_ms = 50
    sent, xs = delayed_plant(delay_ms, sp_ms, 6000, seed=delay_ms)
    comp = DelayCompensator(MODEL, delay_ms / 1000.0)
    checked = 0
    naive: list[float] = []
    for t_s, u in sent:
        comp.record(t_s, u)
        k = int(round(t_s * 1000))
        if k < 500 or k + delay_ms >= len(xs):
            continue
        # measurement taken when the command was sent (the controller's situation)
        pred = comp.predict(xs[k], t_s)
        assert np.allclose(pred, xs[k + delay_ms], atol=1e-6), (t_s, pred - xs[k + delay_ms])
        naive.append(float(np.linalg.norm(xs[k][4:8] - xs[k + delay_ms][4:8])))
        checked += 1
    assert checked > 50
    # the uncompensated measurement is what the vehicle is NOT at when the command lands
    if delay_ms >= 130:
        assert np.median(naive) > 0.1


def test_prediction_with_stale_telemetry_and_wind():
    """Measurement 40 ms old, predict to now + delay, with the wind the plant feels."""
    wind = np.array([0.5, -0.3, 0.1])
    delay_ms, age_ms = 100, 40
    sent, xs = delayed_plant(delay_ms, 20, 3000, seed=9, wind=wind)
    # the wind's body acceleration is held over each RK4 step (it turns with psi), as in the
    # truth's 1 ms steps: same step here for an exact match (10 ms steps differ by ~1e-4)
    comp = DelayCompensator(MODEL, delay_ms / 1000.0, max_step_s=0.001)
    for t_s, u in sent:
        comp.record(t_s, u)
        k = int(round(t_s * 1000))
        if k < 200 or k + delay_ms >= len(xs):
            continue
        pred = comp.predict(xs[k - age_ms], (k - age_ms) / 1000.0,
                            t_target=t_s + delay_ms / 1000.0, wind_enu=wind)
        assert np.allclose(pred, xs[k + delay_ms], atol=1e-6)


def test_history_and_bad_input():
    h = InputHistory(history_s=1.0)
    assert np.all(h.at(0.0) == 0.0)  # nothing sent yet: hover
    h.record(0.0, np.ones(4))
    h.record(0.5, 2 * np.ones(4))
    assert h.at(0.49)[0] == 1.0 and h.at(0.5)[0] == 2.0
    assert [(a, b, u[0]) for a, b, u in h.pieces(0.25, 0.75)] == [(0.25, 0.5, 1.0),
                                                                  (0.5, 0.75, 2.0)]
    for k in range(1, 200):
        h.record(0.5 + 0.05 * k, np.full(4, float(k)))
    assert len(h._t) <= 22  # pruned to the window (+ the command holding into it)
    assert h.at(0.5 + 0.05 * 199 - 0.99)[0] == pytest.approx(
        math.floor((199 * 0.05 - 0.99) / 0.05 + 1e-9))
    with pytest.raises(ValueError, match="before the last"):
        h.record(0.1, np.zeros(4))
    with pytest.raises(ValueError, match="finite"):
        h.record(20.0, np.array([0, 0, np.nan, 0]))
    comp = DelayCompensator(MODEL, 0.1)
    with pytest.raises(ValueError, match="t_target"):
        comp.predict(np.zeros(8), 1.0, t_target=0.5)
    with pytest.raises(ValueError, match="delay_s"):
        DelayCompensator(MODEL, -0.1)
    x = np.arange(8.0)
    assert np.array_equal(DelayCompensator(MODEL, 0.0).predict(x, 3.0), x)
