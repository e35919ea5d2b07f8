"""The station-keeping law (take-off, pre-stream, hold-in-offboard) against a steady wind: on the
model plant with the wind of ``controller.simulate`` (the loop flies air-relative velocity), the
P law alone settles |w| / kp downwind of its target; fed the session observer's estimate
(as :meth:`gcs.engine.procedures.Procedures.stream_simple` does) it settles on it."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from controller.disturbance import DisturbanceObserver
from controller.model import QuadModel, rk4_step
from controller.simulate import wind_acceleration
from gcs.engine.procedures import STATION_KEEP_KP, Procedures

MODEL = QuadModel.from_time_constants((0.5, 0.5, 1 / 3, 0.2), (1, 1, 1, 1), 1.0)
WIND = np.array([0.5, 0.3, 0.0])


def _hold(feed_forward: bool, duration: float = 20.0, period: float = 0.05) -> np.ndarray:
    """Hold (0, 0, 1.5, heading 0.7) from rest there under WIND; the final position error."""
    law = SimpleNamespace(u_max=np.asarray(MODEL.u_max, float))
    obs = DisturbanceObserver(MODEL, 1.5)
    target = np.array([0.0, 0.0, 1.5, 0.7])
    x = np.zeros(8)
    x[0:4] = target
    u_prev = np.zeros(4)
    for k in range(int(duration / period)):
        w_hat = obs.update(k * period, x, u_prev) if feed_forward else None
        u = Procedures.station_keep_u(law, x, target, None, w_hat)  # type: ignore[arg-type]
        for _ in range(10):  # plant at 5 ms, command held over the period
            x = rk4_step(x, u, period / 10, MODEL, 1, wind_acceleration(x, WIND, MODEL))
        u_prev = u
    return x[0:3] - target[0:3]


def test_p_law_alone_sits_downwind_by_w_over_kp() -> None:
    err = _hold(feed_forward=False)
    assert err[0:2] == pytest.approx(WIND[0:2] / STATION_KEEP_KP, abs=0.01)


def test_observer_fed_forward_removes_the_offset() -> None:
    err = _hold(feed_forward=True)
    assert float(np.linalg.norm(err)) < 0.01
