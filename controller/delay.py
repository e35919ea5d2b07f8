"""Delay compensation: predict the measured state over the vehicle's transport delay. Pure.

A vehicle with a delay d applies at time s the command sent at s - d. A command computed now,
from a measurement taken at t_meas, acts from t_meas + d on (plus any telemetry age), and until
then the vehicle is driven by commands already sent, in [t_meas - d, t_meas]. So the
controller should solve from the predicted state

    x(t_meas + d) = x_meas integrated by the model over [t_meas, t_meas + d]
                    under u_applied(s) = u_sent(s - d),

which :class:`DelayCompensator` computes: an input history keyed by send time (each command
held until the next, as the vehicle holds a setpoint), integrated with the model's RK4
(``controller.model.rk4_step``) piece by piece, breaking exactly at every command change, with
steps of at most ``max_step_s``; optionally under a wind estimate (ENU m/s, as
``controller.simulate.wind_acceleration``, held over each RK4 step as the offline loop does).
Time is the vehicle's, in seconds; states and inputs are the paper's (ENU world, FLU body).

Before the first recorded command the vehicle is assumed to get zero (hover); history older
than ``history_s`` is dropped. With d = 0 the measured state is returned unchanged.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from controller.model import NU, NX, QuadModel, rk4_step
from controller.simulate import wind_acceleration


class InputHistory:
    """Commands by send time: ``u(t)`` = the last command sent at or before t (4,)."""

    def __init__(self, history_s: float = 5.0) -> None:
        if not (math.isfinite(history_s) and history_s > 0):
            raise ValueError(f"history_s must be > 0 s, got {history_s!r}")
        self.history_s = float(history_s)
        self._t: list[float] = []
        self._u: list[np.ndarray] = []

    def record(self, t: float, u: np.ndarray) -> None:
        """Command ``u`` (4,) sent at ``t`` (s). Times must not go backwards (ValueError)."""
        u = np.asarray(u, float).reshape(-1)
        if u.shape != (NU,) or not np.all(np.isfinite(u)) or not math.isfinite(t):
            raise ValueError(f"a command is a finite 4-vector at a finite time, got {u!r} at {t}")
        if self._t and t < self._t[-1]:
            raise ValueError(f"command time {t} s is before the last one ({self._t[-1]} s)")
        if self._t and t == self._t[-1]:
            self._u[-1] = u.copy()
        else:
            self._t.append(float(t))
            self._u.append(u.copy())
        # keep one command older than the window (it holds into the window)
        cut = bisect.bisect_right(self._t, t - self.history_s) - 1
        if cut > 0:
            del self._t[:cut]
            del self._u[:cut]

    def at(self, t: float) -> np.ndarray:
        """The command in force at ``t`` (zeros before the first one)."""
        i = bisect.bisect_right(self._t, t) - 1
        return self._u[i].copy() if i >= 0 else np.zeros(NU)

    def pieces(self, t0: float, t1: float) -> list[tuple[float, float, np.ndarray]]:
        """[t0, t1] cut at every command change: (start, end, command) pieces."""
        if t1 <= t0:
            return []
        cuts = [t for t in self._t if t0 < t < t1]
        edges = [t0, *cuts, t1]
        return [(a, b, self.at(a)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


class DelayCompensator:
    """Predicts the state a new command will meet: see the module docstring."""

    def __init__(self, model: QuadModel, delay_s: float, max_step_s: float = 0.01,
                 history_s: float | None = None) -> None:
        if not (math.isfinite(delay_s) and 0.0 <= delay_s <= 2.0):
            raise ValueError(f"delay_s must be in [0, 2] s, got {delay_s!r}")
        if not (math.isfinite(max_step_s) and max_step_s > 0):
            raise ValueError(f"max_step_s must be > 0 s, got {max_step_s!r}")
        self.model = model
        self.delay_s = float(delay_s)
        self.max_step_s = float(max_step_s)
        self.history = InputHistory(history_s or max(5.0, 4 * self.delay_s + 1.0))

    def record(self, t: float, u: np.ndarray) -> None:
        """The command ``u`` (4,) was sent at vehicle time ``t`` (s)."""
        self.history.record(t, u)

    def predict(self, x_meas: np.ndarray, t_meas: float, t_target: float | None = None,
                wind_enu: np.ndarray | None = None) -> np.ndarray:
        """State (8,) at ``t_target`` (default t_meas + delay) from ``x_meas`` measured at
        ``t_meas``, under the commands already sent, delayed by ``delay_s``."""
        x = np.asarray(x_meas, float).reshape(-1)
        if x.shape != (NX,) or not np.all(np.isfinite(x)) or not math.isfinite(t_meas):
            raise ValueError("x_meas must be a finite 8-vector at a finite time")
        t_end = t_meas + self.delay_s if t_target is None else float(t_target)
        if not (math.isfinite(t_end) and t_end >= t_meas):
            raise ValueError(f"t_target must be >= t_meas, got {t_target!r} < {t_meas}")
        d = self.delay_s
        w = None if wind_enu is None else np.asarray(wind_enu, float)
        for a, b, u in self.history.pieces(t_meas - d, t_end - d):
            span = b - a
            n = max(1, math.ceil(span / self.max_step_s - 1e-9))
            h = span / n
            for _ in range(n):
                acc = wind_acceleration(x, w, self.model) if w is not None else None
                x = rk4_step(x, u, h, self.model, 1, acc)
        return x
