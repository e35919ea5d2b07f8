"""The closed-form paths: hover, a straight line (septic rest-to-rest timing), a circle, a helix
and a figure eight. ENU metres, seconds, radians; every derivative is analytic."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from controller.trajectories.base import TWO_PI, Path, PathSample, poly_derivs
from controller.trajectories.checks import as_times, finite, positive, vector


def _zeros_like_p(n: int) -> np.ndarray:
    return np.zeros((n, 3))


class Hover(Path):
    """Constant point ``position`` (ENU m, 3-vector). ``duration`` is None."""

    def __init__(self, position: Sequence[float]) -> None:
        self.position = vector("hover", "position", position)
        self.duration = None
        self.period = None

    def evaluate(self, ts: np.ndarray) -> PathSample:
        ts = as_times(ts)
        n = ts.shape[0]
        z = _zeros_like_p(n)
        return PathSample(ts, np.tile(self.position, (n, 1)), z, z.copy(), z.copy())


# Septic (minimum-snap rest-to-rest) time scaling s(tau) = 35 t^4 - 84 t^5 + 70 t^6 - 20 t^7:
# s(0)=0, s(1)=1, s', s'', s''' zero at both ends; peak s' = 35/16 at tau = 1/2.
_SEPTIC = np.array([0.0, 0.0, 0.0, 0.0, 35.0, -84.0, 70.0, -20.0])
_SEPTIC_PEAK_RATE = 35.0 / 16.0



class Line(Path):
    """Straight line ``start`` -> ``end`` (ENU m) with a septic rest-to-rest time scaling.

    Velocity, acceleration and jerk are zero at both ends (C^3 with the holds before t = 0 and
    after ``duration``). Give exactly one of ``duration`` (s) or ``max_speed`` (m/s); with
    ``max_speed`` the duration is the shortest whose peak speed (at mid-line, 35/16 of the mean
    speed) equals ``max_speed``.
    """

    def __init__(
        self,
        start: Sequence[float],
        end: Sequence[float],
        duration: float | None = None,
        max_speed: float | None = None,
    ) -> None:
        self.start = vector("line", "start", start)
        self.end = vector("line", "end", end)
        self.delta = self.end - self.start
        self.length = float(np.linalg.norm(self.delta))
        if self.length <= 0.0:
            raise ValueError("line: start and end must differ (length 0 m); use hover instead")
        if (duration is None) == (max_speed is None):
            raise ValueError("line: give exactly one of duration (s) or max_speed (m/s)")
        if duration is not None:
            self.duration = positive("line", "duration", duration, "s")
        else:
            vmax = positive("line", "max_speed", max_speed, "m/s")
            self.duration = _SEPTIC_PEAK_RATE * self.length / vmax
        self.period = None
        self._s = poly_derivs(_SEPTIC, 3)

    def evaluate(self, ts: np.ndarray) -> PathSample:
        ts = as_times(ts)
        T = float(self.duration)  # type: ignore[arg-type]
        tau = np.clip(ts / T, 0.0, 1.0)
        inside = (ts > 0.0) & (ts < T)
        vals = []
        for order, c in enumerate(self._s):
            s = np.polynomial.polynomial.polyval(tau, c) / T**order
            if order > 0:
                s = np.where(inside, s, 0.0)
            vals.append(self.start * (order == 0) + s[:, None] * self.delta)
        return PathSample(ts, *vals)

    def tangent_heading(self, ts: np.ndarray) -> tuple[np.ndarray, ...] | None:
        horiz = float(np.hypot(self.delta[0], self.delta[1]))
        if horiz <= 1e-9 * max(1.0, self.length):
            return None
        n = as_times(ts).shape[0]
        psi = math.atan2(self.delta[1], self.delta[0])
        return np.full(n, psi), np.zeros(n), np.zeros(n)


class Circle(Path):
    """Horizontal circle at height ``center[2]``: p = c + r [cos th, sin th, 0].

    th = ``phase`` + s w t with w = 2 pi / ``period`` and s = +1 (CCW) or -1 (``clockwise``).
    ``phase`` (rad) is the polar angle of the start point about the centre. One lap per
    ``period`` (s); periodic forever. Speed r w, centripetal acceleration r w^2.
    """

    _ctx = "circle"

    def __init__(
        self,
        center: Sequence[float],
        radius: float,
        period: float,
        phase: float = 0.0,
        clockwise: bool = False,
    ) -> None:
        ctx = self._ctx
        self.center = vector(ctx, "center", center)
        self.radius = positive(ctx, "radius", radius, "m")
        self.period = positive(ctx, "period", period, "s")
        self.phase = finite(ctx, "phase", phase, "rad")
        if not isinstance(clockwise, bool | np.bool_):
            raise ValueError(f"{ctx}: clockwise must be true or false, got {clockwise!r}")
        self.clockwise = bool(clockwise)
        self.sign = -1.0 if self.clockwise else 1.0
        self.omega = TWO_PI / self.period
        self.duration = self.period

    def _vertical(self, ts: np.ndarray) -> tuple[np.ndarray, ...]:
        n = ts.shape[0]
        z = np.full(n, self.center[2])
        return z, np.zeros(n), np.zeros(n), np.zeros(n)

    def evaluate(self, ts: np.ndarray) -> PathSample:
        ts = as_times(ts)
        r, w, sg = self.radius, self.omega, self.sign
        th = self.phase + sg * w * ts
        c, s = np.cos(th), np.sin(th)
        z, vz, az, jz = self._vertical(ts)
        p = np.stack([self.center[0] + r * c, self.center[1] + r * s, z], axis=1)
        v = np.stack([-sg * r * w * s, sg * r * w * c, vz], axis=1)
        a = np.stack([-r * w**2 * c, -r * w**2 * s, az], axis=1)
        j = np.stack([sg * r * w**3 * s, -sg * r * w**3 * c, jz], axis=1)
        return PathSample(ts, p, v, a, j)

    def _vertical_into(self, ts: np.ndarray, z: np.ndarray, vz: np.ndarray,
                       az: np.ndarray) -> None:
        z[:] = self.center[2]
        vz[:] = 0.0
        az[:] = 0.0

    def reference_rows(
        self, ts: np.ndarray, fixed_yaw: float | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(eta, eta_dot, eta_ddot) rows (n, 4) at times ``ts`` (1-D float array) with the
        tangent yaw (``fixed_yaw`` None) or a constant one: the numbers of ``evaluate`` +
        ``tangent_heading`` (same expressions, bit-identical) written straight into three
        arrays (the per-step reference sampling of ``Trajectory.sample_many``)."""
        r, w, sg = self.radius, self.omega, self.sign
        n = ts.shape[0]
        th = self.phase + sg * w * ts
        c, s = np.cos(th), np.sin(th)
        eta, ed, edd = np.empty((n, 4)), np.empty((n, 4)), np.empty((n, 4))
        eta[:, 0] = self.center[0] + r * c
        eta[:, 1] = self.center[1] + r * s
        ed[:, 0] = -sg * r * w * s
        ed[:, 1] = sg * r * w * c
        edd[:, 0] = -r * w**2 * c
        edd[:, 1] = -r * w**2 * s
        self._vertical_into(ts, eta[:, 2], ed[:, 2], edd[:, 2])
        if fixed_yaw is None:
            eta[:, 3] = th + sg * math.pi / 2.0
            ed[:, 3] = sg * self.omega
        else:
            eta[:, 3] = fixed_yaw
            ed[:, 3] = 0.0
        edd[:, 3] = 0.0
        return eta, ed, edd

    def tangent_heading(self, ts: np.ndarray) -> tuple[np.ndarray, ...]:
        ts = as_times(ts)
        sg = self.sign
        psi = self.phase + sg * self.omega * ts + sg * math.pi / 2.0
        n = ts.shape[0]
        return psi, np.full(n, sg * self.omega), np.zeros(n)


class Helix(Circle):
    """Circle (see :class:`Circle`, CCW) with z = ``center[2]`` + ``climb_rate`` * t.

    ``climb_rate`` (m/s, may be negative or zero). ``duration`` = one lap = ``period``; the
    horizontal motion repeats forever, z keeps changing linearly.
    """

    _ctx = "helix"

    def __init__(
        self,
        center: Sequence[float],
        radius: float,
        period: float,
        climb_rate: float,
        phase: float = 0.0,
    ) -> None:
        super().__init__(center, radius, period, phase=phase, clockwise=False)
        self.climb_rate = finite("helix", "climb_rate", climb_rate, "m/s")

    def _vertical(self, ts: np.ndarray) -> tuple[np.ndarray, ...]:
        n = ts.shape[0]
        z = self.center[2] + self.climb_rate * ts
        return z, np.full(n, self.climb_rate), np.zeros(n), np.zeros(n)

    def _vertical_into(self, ts: np.ndarray, z: np.ndarray, vz: np.ndarray,
                       az: np.ndarray) -> None:
        z[:] = self.center[2] + self.climb_rate * ts
        vz[:] = self.climb_rate
        az[:] = 0.0


class FigureEight(Path):
    """Horizontal lemniscate of Gerono at height ``center[2]``.

    x = cx + r sin th, y = cy + r sin th cos th = cy + (r/2) sin 2th, th = ``phase`` + w t,
    w = 2 pi / ``period``. ``radius`` r (m) is the half-width along x (the half-height along y
    is r/2). Starts at the centre (phase 0) heading north-east; one lap per ``period`` (s);
    periodic forever. The speed never drops below sqrt(7/16) r w, so the tangent is always
    defined.
    """

    def __init__(
        self, center: Sequence[float], radius: float, period: float, phase: float = 0.0
    ) -> None:
        self.center = vector("figure_eight", "center", center)
        self.radius = positive("figure_eight", "radius", radius, "m")
        self.period = positive("figure_eight", "period", period, "s")
        self.phase = finite("figure_eight", "phase", phase, "rad")
        self.omega = TWO_PI / self.period
        self.duration = self.period

    def evaluate(self, ts: np.ndarray) -> PathSample:
        ts = as_times(ts)
        r, w = self.radius, self.omega
        th = self.phase + w * ts
        s1, c1 = np.sin(th), np.cos(th)
        s2, c2 = np.sin(2.0 * th), np.cos(2.0 * th)
        n = ts.shape[0]
        zeros = np.zeros(n)
        p = np.stack(
            [self.center[0] + r * s1, self.center[1] + 0.5 * r * s2, np.full(n, self.center[2])],
            axis=1,
        )
        v = np.stack([r * w * c1, r * w * c2, zeros], axis=1)
        a = np.stack([-r * w**2 * s1, -2.0 * r * w**2 * s2, zeros], axis=1)
        j = np.stack([-r * w**3 * c1, -4.0 * r * w**3 * c2, zeros], axis=1)
        return PathSample(ts, p, v, a, j)
