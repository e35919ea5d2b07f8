"""The mock's height-estimate error: what PX4 SIH's EKF reports on the ground. Pure.

Measured on PX4 SITL (SIH, a70a5583931d; docs/sitl.md): on the ground before arming the local
height estimate wanders 0.1-0.5 m off its origin (0.5 m *below* it in the flight that tripped
the station's geofence floor at take-off), keeps that offset through the flight (the estimate
frame is what is flown), and at touchdown sinks a further 0.1-0.3 m before the land detector
says ON_GROUND. :class:`HeightEstimateError` reproduces that as an offset (ENU m, negative =
below the true height) added to the reported height:

    before arming    e(t) = -ground_drift_m * (1 - exp(-t / ground_drift_tau) / 2)
                     (half of it at boot: PX4's first report is already off its origin)
    at arming        e is frozen: e_arm
    after touchdown  e(t) = e_arm - touchdown_sink_m * (1 - exp(-(t - t_touch) / SINK_TAU_S))
                     (touchdown: on the ground again after having flown since arming)

A new arming starts from the offset it finds. Parameters are the plant's (``--plant-param
ground_drift_m=...``, :mod:`sitl_mock.plant`); all zero: no error (the ``model`` plant).
Times are simulated seconds (the vehicle's clock).
"""

from __future__ import annotations

import math

#: Time constant (s) of the sink after touchdown.
SINK_TAU_S = 0.5


class HeightEstimateError:
    """Offset (ENU m) of the reported height from the true one; call :meth:`update` with the
    vehicle's time and state at each report."""

    def __init__(self, ground_drift_m: float, ground_drift_tau: float,
                 touchdown_sink_m: float) -> None:
        self.drift = float(ground_drift_m)
        self.tau = max(float(ground_drift_tau), 1e-3)
        self.sink = float(touchdown_sink_m)
        self._armed = False
        self._e_arm = 0.0
        self._touch_t: float | None = None
        self.offset = 0.0

    @property
    def active(self) -> bool:
        """True when the error can be non-zero."""
        return self.drift != 0.0 or self.sink != 0.0

    def update(self, t: float, armed: bool, on_ground: bool, has_flown: bool) -> float:
        """The offset (ENU m) at simulated time ``t`` (s) for the vehicle's arming state,
        ground contact and ``has_flown`` (airborne since arming); returns :attr:`offset`."""
        if armed and not self._armed:  # arming: freeze what the ground drift reached
            self._e_arm, self._touch_t = self.offset, None
        self._armed = armed
        if not armed and self._touch_t is None:
            drift = -self.drift * (1.0 - 0.5 * math.exp(-max(t, 0.0) / self.tau))
            self.offset = min(self.offset, drift)
            return self.offset
        if armed and has_flown and on_ground and self._touch_t is None:
            self._touch_t = t
        if self._touch_t is not None:
            k = 1.0 - math.exp(-max(t - self._touch_t, 0.0) / SINK_TAU_S)
            self.offset = self._e_arm - self.sink * k
        return self.offset
