"""Estimation around the NMPC of one tracking loop (:mod:`gcs.engine.tracking`): the wind
observer (``controller.disturbance``) fed every measured state and the input the vehicle
applied, the delay compensation (``controller.delay``) that predicts the measured state
over the vehicle's delay with the commands already sent, and (``velocity_bias_estimate``) the
reported velocity held to the reported position first (``controller.velocity_bias``). The
mission's ``[controller]`` keys (:class:`gcs.mission.EstimationSpec`) say which run."""

from __future__ import annotations

import inspect

import numpy as np

from controller.delay import DelayCompensator, InputHistory
from controller.disturbance import DisturbanceObserver
from controller.model import QuadModel
from controller.simulate import Controller
from controller.velocity_bias import VelocityBiasObserver
from gcs.mission import EstimationSpec


def takes_wind(controller: Controller) -> bool:
    """``controller.step`` accepts ``wind_enu=`` (the NMPC does; a test controller may not)."""
    try:
        return "wind_enu" in inspect.signature(controller.step).parameters
    except (TypeError, ValueError):
        return False


class LoopEstimator:
    """Wind observer and delay compensation of one tracking loop (see the module docstring
    of :mod:`gcs.engine.tracking`).

    Times are vehicle seconds, states the paper's (8,) ENU/FLU, inputs body FLU (4,). Call
    :meth:`seed` once with the input in force when tracking starts, then per step
    :meth:`observe` (the new measured state), :meth:`predict` (the state to solve from) and,
    after the gate, :meth:`sent` (what left for the vehicle)."""

    def __init__(
        self,
        spec: EstimationSpec,
        model: QuadModel,
        wind_capable: bool,
        observer: DisturbanceObserver | None = None,
    ) -> None:
        """``observer``: the session's (:attr:`gcs.engine.procedures.Procedures.observer`,
        fed since take-off) to continue from; None: a new one (if the spec asks for it)."""
        self.observer: DisturbanceObserver | None = None
        if spec.disturbance_estimate and wind_capable:
            self.observer = observer or DisturbanceObserver(
                model, spec.disturbance_time_constant_s
            )
        self.delay_s = float(spec.delay_s)
        # RK4 steps of <= 20 ms over the delay: ~2e-4 m from 10 ms steps, half the time
        self.comp = (DelayCompensator(model, self.delay_s, max_step_s=0.02)
                     if self.delay_s > 0 else None)
        self.history = self.comp.history if self.comp is not None else InputHistory()
        self._t_prev: float | None = None
        self._t_sent: float | None = None
        self.velocity_bias = (VelocityBiasObserver(spec.velocity_bias_time_constant_s)
                              if spec.velocity_bias_estimate else None)

    @property
    def wind(self) -> np.ndarray | None:
        """The current wind estimate (3,) ENU m/s, or None when the observer is off."""
        return None if self.observer is None else self.observer.estimate

    def seed(self, t: float, u: np.ndarray | None) -> None:
        """The input in force at ``t`` (the station-keeping stream's last setpoint), and
        since the last state the observer saw before tracking."""
        if u is not None:
            self.sent(t if self._t_prev is None else min(t, self._t_prev), u)

    def consistent(self, t: float, x: np.ndarray) -> np.ndarray:
        """``x`` measured at ``t`` with its velocity held to its position (the velocity-bias
        observer updated; ``x`` itself when that is off)."""
        if self.velocity_bias is None:
            return x
        self.velocity_bias.update(float(t), x)
        return self.velocity_bias.correct(x)

    def observe(self, t: float, x: np.ndarray) -> np.ndarray | None:
        """Update the observer with the state ``x`` measured at ``t``; the estimate (or None).
        The input over the interval is the one the vehicle applied at its middle: the command
        sent ``delay_s`` earlier (the delay the loop knows; 0 without compensation)."""
        if self.observer is None:
            return None
        t_prev, self._t_prev = self._t_prev, float(t)
        t_mid = float(t) if t_prev is None else 0.5 * (t_prev + float(t))
        return self.observer.update(float(t), x, self.history.at(t_mid - self.delay_s))

    def predict(self, t: float, x: np.ndarray) -> np.ndarray:
        """The state the next command meets: ``x`` predicted over the delay (else ``x``)."""
        if self.comp is None:
            return x
        return self.comp.predict(x, float(t), wind_enu=self.wind)

    def sent(self, t: float, u: np.ndarray) -> None:
        """The command ``u`` left for the vehicle at vehicle time ``t`` (s)."""
        u = np.asarray(u, dtype=float)
        if np.all(np.isfinite(u)) and (self._t_sent is None or t >= self._t_sent):
            self.history.record(float(t), u)
            self._t_sent = float(t)

    def paused(self) -> None:
        """A pause: forget the interval (the estimate is kept)."""
        if self.observer is not None:
            self.observer.reset(self.observer.estimate)
        if self.velocity_bias is not None:
            self.velocity_bias.reset()
        self._t_prev = None
