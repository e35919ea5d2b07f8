"""The reported velocity held to the reported position: a bias observer. Pure.

A vehicle's estimator reports position and velocity; on a consistent estimator the velocity is
the position's derivative. PX4 SIH's is not: its reported horizontal velocity differs from the
derivative of its reported position by a slowly varying offset of 0.2-0.3 m/s (docs/sitl.md,
"PX4 SIH's velocity"). An NMPC that trusts such a velocity predicts positions wrongly by that
much per second and chases the difference. :class:`VelocityBiasObserver` estimates the offset

    b = low-pass_T( d p / dt - v )          (world frame, ENU m/s, per axis)

from consecutive samples (the position increment over the interval against the trapezoid of
the reported velocity), first-order with time constant ``time_constant_s``, each axis clipped
to ``max_bias`` (m/s): a larger disagreement is a jump of the estimate, not a bias to follow.
:meth:`correct` returns the state with ``v + b`` (rotated back into the body by yaw). On a
consistent vehicle b stays ~0 (the mock: below 1e-3 m/s in calm air).

State layout: the paper's (8,) [x, y, z, psi, u, v, w, r] (ENU m, rad; body FLU m/s, rad/s).
"""

from __future__ import annotations

import math

import numpy as np

from controller.frames import body_to_world_enu, world_to_body_enu

#: Intervals longer than this (s) restart the observer (a pause, a gap in telemetry).
MAX_GAP_S = 0.5


class VelocityBiasObserver:
    """Estimates the offset between the position's derivative and the reported velocity."""

    def __init__(self, time_constant_s: float = 2.0, max_bias: float = 0.5) -> None:
        if not (math.isfinite(time_constant_s) and time_constant_s > 0):
            raise ValueError(f"time_constant_s must be > 0 s, got {time_constant_s!r}")
        if not (math.isfinite(max_bias) and max_bias > 0):
            raise ValueError(f"max_bias must be > 0 m/s, got {max_bias!r}")
        self.time_constant_s = float(time_constant_s)
        self.max_bias = float(max_bias)
        self.bias = np.zeros(3)
        self._prev: tuple[float, np.ndarray, np.ndarray] | None = None

    def update(self, t: float, x: np.ndarray) -> np.ndarray:
        """Feed the state ``x`` measured at vehicle time ``t`` (s); the bias (3,) ENU m/s."""
        x = np.asarray(x, dtype=float)
        p = x[0:3].copy()
        v = np.empty(3)
        v[0:2] = body_to_world_enu(np.array([x[4], x[5], 0.0]), float(x[3]))[0:2]
        v[2] = x[6]
        prev, self._prev = self._prev, (float(t), p, v)
        if prev is None or not np.all(np.isfinite(x[0:7])):
            return self.bias
        dt = float(t) - prev[0]
        if not (0.0 < dt <= MAX_GAP_S):
            return self.bias
        innovation = (p - prev[1]) / dt - 0.5 * (v + prev[2])
        gain = 1.0 - math.exp(-dt / self.time_constant_s)
        self.bias = np.clip(self.bias + gain * (innovation - self.bias),
                            -self.max_bias, self.max_bias)
        return self.bias

    def correct(self, x: np.ndarray) -> np.ndarray:
        """``x`` with the bias added to its velocity (a new array)."""
        out = np.array(x, dtype=float)
        vw = body_to_world_enu(np.array([out[4], out[5], 0.0]), float(out[3]))
        vw[0:2] += self.bias[0:2]
        out[4:6] = world_to_body_enu(np.array([vw[0], vw[1], 0.0]), float(out[3]))[0:2]
        out[6] += self.bias[2]
        return out

    def reset(self) -> None:
        """Forget the last sample (a pause); the bias is kept."""
        self._prev = None
