"""The tracking loop's estimation around the NMPC: mission keys and :class:`LoopEstimator`,
checked against a plant integrated here (delayed input, constant wind), not against itself."""

from __future__ import annotations

import numpy as np
import pytest

from controller.model import QuadModel, rk4_step
from controller.simulate import wind_acceleration
from gcs.engine.estimation import LoopEstimator, takes_wind
from gcs.mission import EstimationSpec, MissionError, parse_mission

BASE = """
name = "t"
[trajectory]
type = "circle"
center = [0, 0, 1.5]
radius = 2.0
period = 20.0
"""
MODEL = QuadModel.from_time_constants((0.5, 0.5, 1 / 3, 0.2), (1, 1, 1, 1), 1.0)


def test_defaults_estimate_on_and_no_delay_compensation() -> None:
    m = parse_mission(BASE)
    assert m.estimation == EstimationSpec(True, 1.5, 0.0)


def test_delay_switches_compensation_on_unless_told_not_to() -> None:
    m = parse_mission(BASE + "[vehicle]\ndelay = 0.12\n")
    assert m.estimation.delay_s == pytest.approx(0.12)
    m = parse_mission(BASE + "[vehicle]\ndelay = 0.12\n[controller]\ndelay_compensation = false"
                      "\ndisturbance_estimate = false\ndisturbance_time_constant = 3\n")
    assert m.estimation == EstimationSpec(False, 3.0, 0.0)


@pytest.mark.parametrize("extra,key", [
    ("[controller]\ndelay_compensation = true\n", "controller.delay_compensation"),
    ("[controller]\ndisturbance_time_constant = 0\n", "controller.disturbance_time_constant"),
    ("[controller]\ndisturbance_estimate = 3\n", "controller.disturbance_estimate"),
])
def test_bad_keys_are_named(extra: str, key: str) -> None:
    with pytest.raises(MissionError) as info:
        parse_mission(BASE + extra, "m.toml")
    assert info.value.key == key, str(info.value)
    assert "\n" not in str(info.value)


def _delayed_flight(delay: float, wind: np.ndarray, n: int = 120, dt: float = 0.05):
    """Plant = the model with the input delayed by ``delay`` and a constant wind; commands
    change every dt. Returns times, states at them, and the commands sent at them."""
    rng = np.random.default_rng(3)
    cmds = np.clip(rng.normal(0, 0.5, (n, 4)), -1, 1)
    x = np.zeros(8)
    x[2] = 1.5
    fine = 0.005
    ts, xs = [], []
    for k in range(n):
        ts.append(k * dt)
        xs.append(x.copy())
        for j in range(int(round(dt / fine))):
            s = k * dt + j * fine
            i = int(np.floor((s - delay) / dt + 1e-9))
            u = cmds[i] if i >= 0 else np.zeros(4)
            x = rk4_step(x, u, fine, MODEL, 1, wind_acceleration(x, wind, MODEL))
    return np.array(ts), np.array(xs), cmds


def test_prediction_over_the_delay_meets_the_delayed_plant() -> None:
    d, wind = 0.15, np.array([0.4, -0.2, 0.0])
    t, xs, cmds = _delayed_flight(d, wind)
    est = LoopEstimator(EstimationSpec(False, 1.5, d), MODEL, True)
    errs, naive = [], []
    k_d = int(round(d / 0.05))
    for k in range(len(t) - k_d):
        est.sent(t[k], cmds[k])
        if k >= 20:
            # the observer is off here: predict under the true wind through the compensator
            xp = est.comp.predict(xs[k], t[k], wind_enu=wind)
            errs.append(np.abs(xp - xs[k + k_d]).max())
            naive.append(np.abs(xs[k] - xs[k + k_d]).max())
    assert max(errs) < 5e-3, max(errs)  # RK4 in 20 ms steps vs the 5 ms plant
    assert np.mean(naive) > 20 * np.mean(errs)


def test_observer_in_the_loop_finds_the_wind() -> None:
    wind = np.array([0.5, 0.3, 0.0])
    t, xs, cmds = _delayed_flight(0.0, wind, n=200)
    est = LoopEstimator(EstimationSpec(True, 1.5, 0.0), MODEL, True)
    est.seed(0.0, np.zeros(4))
    for k in range(len(t)):
        w = est.observe(t[k], xs[k])
        est.sent(t[k], cmds[k])
    assert w is not None and np.abs(w - wind).max() < 0.02, w
    assert np.array_equal(est.predict(t[-1], xs[-1]), xs[-1])  # no delay: the measured state


def test_wind_capability_is_read_from_the_signature() -> None:
    class Calm:
        def step(self, x, t, reference):  # noqa: ANN001, ANN201
            return None

    class Windy:
        def step(self, x, t, reference, wind_enu=None):  # noqa: ANN001, ANN201
            return None

    assert not takes_wind(Calm()) and takes_wind(Windy())
    assert LoopEstimator(EstimationSpec(), MODEL, takes_wind(Calm())).wind is None
