"""Reference library for the NMPC: smooth position paths combined with a yaw mode.

Everything is in the paper frame: world ENU metres (x east, y north, z up), yaw in rad CCW
from +x, unwrapped (continuous over many laps). Times are seconds from the start of the
reference.

Design
------
* A :class:`Path` gives the position p(t) and its first three time derivatives (m, m/s, m/s^2,
  m/s^3, each ``(n, 3)``) at times ``ts``, analytically and vectorised over ``ts``.
* A :class:`YawMode` is bound to a path (``yaw.bind(path)``) and turns the path's derivatives
  into psi, psi', psi'' (rad, rad/s, rad/s^2, each ``(n,)``).
* :class:`Trajectory` (``Trajectory(path, yaw)``) combines both into a
  :class:`controller.reference.Reference`: eta = [p, psi], eta_dot = [p', psi'],
  eta_ddot = [p'', psi''].

Finite paths (:class:`Line`, :class:`Waypoints`) hold still at their start before t = 0 and at
their end after ``duration`` (all derivatives exactly zero there). Periodic paths
(:class:`Circle`, :class:`FigureEight`, :class:`Helix`) repeat forever (also for t < 0);
their ``duration`` is one lap. :class:`Hover` is constant with ``duration`` None.

Unwrapped heading (tangent and look-at yaw)
-------------------------------------------
Both are the angle of a planar vector q(t) (tangent: the horizontal velocity; look-at: the
horizontal vector from the vehicle to the point). psi, psi', psi'' are computed analytically
from q, q', q'' (psi' = (q x q')/|q|^2, psi'' = (q x q'')/|q|^2 - 2 (q x q')(q . q')/|q|^4).
The 2*pi branch comes from a lookup table built once at bind time: q is sampled on a dense
grid over one duration (finite paths) or one period (periodic paths), the atan2 angle is
unwrapped along the grid (refining the grid until no step exceeds 0.5 rad), and at query time
the analytic atan2 value is moved to the 2*pi branch nearest the linearly interpolated table
value. For a periodic path a query at t = t' + k*period returns the value at t' plus k times
the net winding of one lap. So any single-sample call at any t gives the same continuous
function (no dependence on call history). Circle, Helix and Line have an exact analytic tangent
heading (phase + w t +- pi/2, or the constant line direction) that is used instead.

Where the heading is undefined (tangent: horizontal speed below ``min_speed``; look-at:
vehicle within ``min_distance`` of the point horizontally, or of the path's largest distance if
that is smaller) the yaw is bridged by a polynomial in time that matches psi, psi', psi''
at both ends of the gap (quintic Hermite), so the reference stays C^2 and turns the short way.
A gap at the start of a finite path uses a quartic with psi' = psi'' = 0 at t = 0 that joins
the heading the path is about to take; a gap at the end uses psi' = psi'' = 0 at ``duration``
and holds the last heading. Consequently the yaw is at rest (psi' = psi'' = 0) at the start and
end of a Line or Waypoints flight and while holding before/after it. If the heading is never
defined (Hover, a vertical line, a path never reaching ``min_speed``) the yaw is ``fallback``
(0 rad if None) with zero derivatives.
"""

from __future__ import annotations

import inspect
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from controller.reference import RefBatch, Reference

TWO_PI = 2.0 * math.pi

__all__ = [
    "PathSample",
    "Path",
    "Hover",
    "Line",
    "Circle",
    "FigureEight",
    "Helix",
    "Waypoints",
    "YawMode",
    "YawFixed",
    "YawTangent",
    "YawLookAt",
    "Trajectory",
    "TRAJECTORY_KINDS",
    "YAW_KINDS",
    "make_trajectory",
    "make_yaw",
]


# ----------------------------------------------------------------------------- validation


def _finite(ctx: str, name: str, value: object, unit: str = "") -> float:
    try:
        val = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{ctx}: {name} must be a number{_u(unit)}, got {value!r}") from None
    if not math.isfinite(val):
        raise ValueError(f"{ctx}: {name} must be finite, got {value!r}")
    return val


def _u(unit: str) -> str:
    return f" ({unit})" if unit else ""


def _positive(ctx: str, name: str, value: object, unit: str) -> float:
    val = _finite(ctx, name, value, unit)
    if val <= 0.0:
        raise ValueError(f"{ctx}: {name} must be > 0 {unit}, got {value!r}")
    return val


def _vec(ctx: str, name: str, value: object, sizes: tuple[int, ...] = (3,)) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"{ctx}: {name} must be a {_sizes(sizes)} of numbers, got {value!r}"
        ) from None
    if arr.ndim != 1 or arr.shape[0] not in sizes:
        raise ValueError(f"{ctx}: {name} must be a {_sizes(sizes)} (m), got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{ctx}: {name} must have finite entries, got {value!r}")
    return arr.copy()


def _sizes(sizes: tuple[int, ...]) -> str:
    return " or ".join(f"{s}-vector" for s in sizes)


def _times(ts: np.ndarray | Sequence[float] | float) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(ts, dtype=float))
    if arr.ndim != 1:
        raise ValueError(f"ts must be a 1-D array of times (s), got shape {arr.shape}")
    return arr


# ----------------------------------------------------------------------------- paths


@dataclass(frozen=True)
class PathSample:
    """Position path at times ``t`` (n,): p (m), v = p' (m/s), a = p'' (m/s^2), j = p''' (m/s^3),
    each (n, 3), ENU."""

    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray


class Path(ABC):
    """A smooth position path p(t) (ENU m) with analytic derivatives up to the third."""

    #: Natural length (s): the flight time of a finite path, one lap of a periodic one, or None.
    duration: float | None = None
    #: Period (s) of the horizontal (x, y) motion for periodic paths, else None.
    period: float | None = None

    @abstractmethod
    def evaluate(self, ts: np.ndarray) -> PathSample:
        """p, p', p'', p''' at times ``ts`` (s, (n,))."""

    def tangent_heading(self, ts: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """Exact unwrapped tangent heading (psi, psi', psi'') if known analytically, else None."""
        return None


def _zeros_like_p(n: int) -> np.ndarray:
    return np.zeros((n, 3))


class Hover(Path):
    """Constant point ``position`` (ENU m, 3-vector). ``duration`` is None."""

    def __init__(self, position: Sequence[float]) -> None:
        self.position = _vec("hover", "position", position)
        self.duration = None
        self.period = None

    def evaluate(self, ts: np.ndarray) -> PathSample:
        ts = _times(ts)
        n = ts.shape[0]
        z = _zeros_like_p(n)
        return PathSample(ts, np.tile(self.position, (n, 1)), z, z.copy(), z.copy())


# Septic (minimum-snap rest-to-rest) time scaling s(tau) = 35 t^4 - 84 t^5 + 70 t^6 - 20 t^7:
# s(0)=0, s(1)=1, s', s'', s''' zero at both ends; peak s' = 35/16 at tau = 1/2.
_SEPTIC = np.array([0.0, 0.0, 0.0, 0.0, 35.0, -84.0, 70.0, -20.0])
_SEPTIC_PEAK_RATE = 35.0 / 16.0


def _poly_derivs(coeffs: np.ndarray, orders: int) -> list[np.ndarray]:
    """Coefficient arrays of the first ``orders`` derivatives (axis 0 = ascending power)."""
    out = [coeffs]
    c = coeffs
    for _ in range(orders):
        k = np.arange(1, c.shape[0]).reshape((-1,) + (1,) * (c.ndim - 1))
        c = c[1:] * k
        out.append(c)
    return out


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
        self.start = _vec("line", "start", start)
        self.end = _vec("line", "end", end)
        self.delta = self.end - self.start
        self.length = float(np.linalg.norm(self.delta))
        if self.length <= 0.0:
            raise ValueError("line: start and end must differ (length 0 m); use hover instead")
        if (duration is None) == (max_speed is None):
            raise ValueError("line: give exactly one of duration (s) or max_speed (m/s)")
        if duration is not None:
            self.duration = _positive("line", "duration", duration, "s")
        else:
            vmax = _positive("line", "max_speed", max_speed, "m/s")
            self.duration = _SEPTIC_PEAK_RATE * self.length / vmax
        self.period = None
        self._s = _poly_derivs(_SEPTIC, 3)

    def evaluate(self, ts: np.ndarray) -> PathSample:
        ts = _times(ts)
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
        n = _times(ts).shape[0]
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
        self.center = _vec(ctx, "center", center)
        self.radius = _positive(ctx, "radius", radius, "m")
        self.period = _positive(ctx, "period", period, "s")
        self.phase = _finite(ctx, "phase", phase, "rad")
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
        ts = _times(ts)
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
        ts = _times(ts)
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
        self.climb_rate = _finite("helix", "climb_rate", climb_rate, "m/s")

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
        self.center = _vec("figure_eight", "center", center)
        self.radius = _positive("figure_eight", "radius", radius, "m")
        self.period = _positive("figure_eight", "period", period, "s")
        self.phase = _finite("figure_eight", "phase", phase, "rad")
        self.omega = TWO_PI / self.period
        self.duration = self.period

    def evaluate(self, ts: np.ndarray) -> PathSample:
        ts = _times(ts)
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


def _poly_abs_max(coeffs_xyz: np.ndarray) -> float:
    """max over tau in [0, 1] of |c(tau)| for a vector polynomial (deg+1, 3), exact via roots."""
    P = np.polynomial.polynomial
    sq = np.zeros(1)
    for k in range(coeffs_xyz.shape[1]):
        sq = P.polyadd(sq, P.polymul(coeffs_xyz[:, k], coeffs_xyz[:, k]))
    cand = [0.0, 1.0]
    dsq = P.polyder(sq)
    if np.any(np.abs(dsq) > 0):
        dsq = np.trim_zeros(dsq, "b")
        if dsq.shape[0] > 1:
            roots = P.polyroots(dsq)
            real = roots[np.abs(roots.imag) < 1e-7].real
            cand.extend(float(x) for x in real if 0.0 <= x <= 1.0)
    vals = P.polyval(np.array(cand), sq)
    return float(math.sqrt(max(0.0, float(np.max(vals)))))


def _trapezoid_allocation(
    points: np.ndarray, v_max: float, a_max: float
) -> tuple[np.ndarray, np.ndarray]:
    """Segment times (s) and knot speeds (m/s) of a trapezoidal speed profile along ``points``.

    At rest at both ends; through an interior point the speed is at most
    v_max (1 + cos turn_angle) / 2 (full speed straight on, half at 90 deg, stop for a U-turn);
    accelerations at most ``a_max`` (forward/backward pass). Each segment gets the time the
    profile spends on it, so the spline slows down where the polyline turns.
    """
    seg = np.diff(points, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    unit = seg / lengths[:, None]
    m = lengths.shape[0]
    v_knot = np.zeros(m + 1)
    if m > 1:
        cos_turn = np.clip(np.sum(unit[:-1] * unit[1:], axis=1), -1.0, 1.0)
        v_knot[1:-1] = v_max * (0.5 * (1.0 + cos_turn)) ** 2
    for i in range(m):  # forward pass: reachable from the previous knot
        v_knot[i + 1] = min(v_knot[i + 1], math.sqrt(v_knot[i] ** 2 + 2.0 * a_max * lengths[i]))
    for i in range(m - 1, -1, -1):  # backward pass: able to slow down for the next knot
        v_knot[i] = min(v_knot[i], math.sqrt(v_knot[i + 1] ** 2 + 2.0 * a_max * lengths[i]))
    times = np.empty(m)
    for i in range(m):
        v0, v1, d = v_knot[i], v_knot[i + 1], lengths[i]
        v_p = min(v_max, math.sqrt(a_max * d + 0.5 * (v0**2 + v1**2)))
        d_acc = (v_p**2 - v0**2) / (2.0 * a_max)
        d_dec = (v_p**2 - v1**2) / (2.0 * a_max)
        cruise = max(0.0, d - d_acc - d_dec) / v_p
        times[i] = (v_p - v0) / a_max + (v_p - v1) / a_max + cruise
    return times, v_knot


class Waypoints(Path):
    """Piecewise septic (degree-7) spline through ``points`` (>= 2, ENU m), at rest at both ends.

    Every knot is passed exactly; velocity, acceleration and jerk are zero at the first and last
    point and continuous at every interior knot (C^3). Two constructions (``spline``):

    * ``"hermite"`` (default): each segment is a septic Hermite polynomial; at an interior knot
      the velocity points along the bisector of the adjacent segment directions with speed
      ``max_speed * ((1 + cos turn) / 2)^2`` (full speed straight on, a quarter at 90 deg, a
      stop for a U-turn; limited by reachability at the nominal acceleration), acceleration and
      jerk are zero there. Local: a waypoint only shapes its two segments, so it stays close to
      the polyline (e.g. <= 0.45 m off the polyline on a 5 m square at 2 m/s).
    * ``"min_snap"``: the minimum-snap spline for the segment times (derivatives 1..6
      continuous); smoother, but it swings wider at corners (e.g. ~1.9 m on the same square).

    Segment times start from the time a trapezoidal speed profile with those knot speeds spends
    on each segment (cruise ``max_speed``, acceleration ``max_accel``, or max_speed/2 per second
    if None) and are then scaled by one common factor (which leaves the shape unchanged) so that
    the peak speed (3-D norm) is exactly ``max_speed`` (m/s), or the peak acceleration exactly
    ``max_accel`` (m/s^2) if that binds first. Peaks are found exactly (real roots of
    d|p'|^2/dtau per segment), so densely sampled speed and acceleration never exceed the
    limits. Holds at the first point before t = 0 and at the last after ``duration``.
    """

    def __init__(
        self,
        points: Sequence[Sequence[float]],
        max_speed: float,
        max_accel: float | None = None,
        spline: str = "hermite",
    ) -> None:
        ctx = "waypoints"
        if spline not in ("hermite", "min_snap"):
            raise ValueError(f"{ctx}: spline must be 'hermite' or 'min_snap', got {spline!r}")
        self.spline = spline
        try:
            pts = np.asarray(points, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(
                f"{ctx}: points must be a list of 3-vectors (m), got {points!r}"
            ) from None
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(
                f"{ctx}: points must be a list of 3-vectors (m), got shape {pts.shape}"
            )
        if pts.shape[0] < 2:
            raise ValueError(f"{ctx}: points needs at least 2 points, got {pts.shape[0]}")
        if not np.all(np.isfinite(pts)):
            raise ValueError(f"{ctx}: points must have finite entries")
        lengths = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        for i, d in enumerate(lengths):
            if d <= 1e-9:
                raise ValueError(f"{ctx}: points {i} and {i + 1} coincide (segment length {d} m)")
        self.max_speed = _positive(ctx, "max_speed", max_speed, "m/s")
        self.max_accel = (
            None if max_accel is None else _positive(ctx, "max_accel", max_accel, "m/s^2")
        )
        self.points = pts
        self.period = None
        m = pts.shape[0] - 1
        a_nom = self.max_accel if self.max_accel is not None else 0.5 * self.max_speed
        seg_t, v_knot = _trapezoid_allocation(pts, self.max_speed, a_nom)
        if spline == "hermite":
            coeffs = self._hermite(pts, seg_t, v_knot)
        else:
            coeffs = self._solve(pts, seg_t)  # (m, 8, 3) in normalised tau per segment
        d1 = _poly_derivs(np.moveaxis(coeffs, 1, 0), 2)  # each (8-k, m, 3)
        v_peak = max(_poly_abs_max(d1[1][:, i, :]) / seg_t[i] for i in range(m))
        scale = v_peak / self.max_speed
        if self.max_accel is not None:
            a_peak = max(_poly_abs_max(d1[2][:, i, :]) / seg_t[i] ** 2 for i in range(m))
            scale = max(scale, math.sqrt(a_peak / self.max_accel))
        # Uniform scaling of all segment times leaves the tau-coefficients unchanged (the
        # continuity equations only involve ratios of segment times) and divides speed by scale
        # and acceleration by scale^2. A tiny margin absorbs rounding.
        seg_t = seg_t * scale * (1.0 + 1e-9)
        self.segment_durations = seg_t
        self.knot_times = np.concatenate([[0.0], np.cumsum(seg_t)])
        self.duration = float(self.knot_times[-1])
        # Coefficients in powers of tau for each derivative order, physical units: (m, 8-k, 3).
        self._c = [
            np.moveaxis(c, 0, 1) / seg_t[:, None, None] ** k
            for k, c in enumerate(_poly_derivs(np.moveaxis(coeffs, 1, 0), 3))
        ]

    @staticmethod
    def _hermite(pts: np.ndarray, seg_t: np.ndarray, v_knot: np.ndarray) -> np.ndarray:
        """Septic Hermite coefficients (m, 8, 3) in tau: knot velocity along the bisector of
        the adjacent segment directions with speed ``v_knot`` (m/s), zero acceleration and jerk
        at every knot (so derivatives 1..3 are continuous)."""
        seg = np.diff(pts, axis=0)
        unit = seg / np.linalg.norm(seg, axis=1)[:, None]
        m = seg.shape[0]
        direction = np.zeros((m + 1, 3))
        if m > 1:
            bis = unit[:-1] + unit[1:]
            norm = np.linalg.norm(bis, axis=1)
            ok = norm > 1e-9
            direction[1:-1][ok] = bis[ok] / norm[ok, None]
        vel = direction * v_knot[:, None]  # (m+1, 3) m/s
        fact = [math.factorial(k) for k in range(8)]
        A = np.zeros((8, 8))
        for order in range(4):
            for k in range(order, 8):
                A[order, k] = fact[k] / fact[k - order] * (0.0 if k > order else 1.0)
                A[4 + order, k] = fact[k] / fact[k - order]
        A_inv = np.linalg.inv(A)
        coeffs = np.empty((m, 8, 3))
        for i in range(m):
            rhs = np.zeros((8, 3))
            rhs[0] = pts[i]
            rhs[1] = vel[i] * seg_t[i]
            rhs[4] = pts[i + 1]
            rhs[5] = vel[i + 1] * seg_t[i]
            coeffs[i] = A_inv @ rhs
        return coeffs

    @staticmethod
    def _solve(pts: np.ndarray, seg_t: np.ndarray) -> np.ndarray:
        """Septic coefficients (m, 8, 3) in tau = (t - t_i)/T_i of the minimum-snap spline."""
        m = pts.shape[0] - 1
        n = 8 * m
        A = np.zeros((n, n))
        b = np.zeros((n, 3))
        fact = [math.factorial(k) for k in range(8)]

        def row_at(tau: float, order: int) -> np.ndarray:
            """d^order/dtau^order of [1, tau, ..., tau^7] at tau (0 or 1)."""
            r = np.zeros(8)
            for k in range(order, 8):
                r[k] = fact[k] / fact[k - order] * tau ** (k - order)
            return r

        row = 0
        A[row, 0:8] = row_at(0.0, 0)
        b[row] = pts[0]
        row += 1
        for order in (1, 2, 3):
            A[row, 0:8] = row_at(0.0, order)
            row += 1
        last = 8 * (m - 1)
        A[row, last : last + 8] = row_at(1.0, 0)
        b[row] = pts[-1]
        row += 1
        for order in (1, 2, 3):
            A[row, last : last + 8] = row_at(1.0, order)
            row += 1
        for j in range(1, m):
            left, right = 8 * (j - 1), 8 * j
            A[row, left : left + 8] = row_at(1.0, 0)
            b[row] = pts[j]
            row += 1
            A[row, right : right + 8] = row_at(0.0, 0)
            b[row] = pts[j]
            row += 1
            ratio = seg_t[j - 1] / seg_t[j]
            for order in range(1, 7):
                A[row, left : left + 8] = row_at(1.0, order)
                A[row, right : right + 8] = -row_at(0.0, order) * ratio**order
                row += 1
        sol = np.linalg.solve(A, b)
        return sol.reshape(m, 8, 3)

    def evaluate(self, ts: np.ndarray) -> PathSample:
        ts = _times(ts)
        T = self.duration
        tc = np.clip(ts, 0.0, T)
        seg = np.clip(
            np.searchsorted(self.knot_times, tc, side="right") - 1,
            0,
            len(self.segment_durations) - 1,
        )
        tau = (tc - self.knot_times[seg]) / self.segment_durations[seg]
        inside = ((ts > 0.0) & (ts < T))[:, None]
        out = []
        for order, c in enumerate(self._c):
            deg = c.shape[1]
            powers = tau[:, None] ** np.arange(deg)[None, :]  # (n, deg)
            val = np.einsum("nk,nkd->nd", powers, c[seg])
            if order > 0:
                val = np.where(inside, val, 0.0)
            out.append(val)
        # Exact end points while holding.
        out[0] = np.where((ts <= 0.0)[:, None], self.points[0], out[0])
        out[0] = np.where((ts >= T)[:, None], self.points[-1], out[0])
        return PathSample(ts, *out)


# ----------------------------------------------------------------------------- angle tracking


def _angle_derivs(q: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> tuple[np.ndarray, ...]:
    """atan2 angle of planar q (n, 2) and its first two time derivatives from q', q''."""
    raw = np.arctan2(q[:, 1], q[:, 0])
    n2 = q[:, 0] ** 2 + q[:, 1] ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        cross1 = q[:, 0] * q1[:, 1] - q[:, 1] * q1[:, 0]
        cross2 = q[:, 0] * q2[:, 1] - q[:, 1] * q2[:, 0]
        dot1 = q[:, 0] * q1[:, 0] + q[:, 1] * q1[:, 1]
        d1 = cross1 / n2
        d2 = cross2 / n2 - 2.0 * cross1 * dot1 / n2**2
    return raw, d1, d2


def _bridge_poly(
    h: float, left: tuple[float, float, float] | None, right: tuple[float, float, float] | None
) -> np.ndarray:
    """Polynomial in local time s in [0, h] (ascending coefficients, physical units).

    ``left``/``right`` are (psi, psi', psi'') to match at s = 0 / s = h; None means "at rest":
    psi' = psi'' = 0 at that end with psi free (quartic). Both given: quintic Hermite.
    """
    rows: list[np.ndarray] = []
    rhs: list[float] = []
    deg = 5 if (left is not None and right is not None) else 4

    def cond(s: float, order: int, value: float) -> None:
        r = np.zeros(deg + 1)
        for k in range(order, deg + 1):
            r[k] = math.factorial(k) / math.factorial(k - order) * s ** (k - order)
        rows.append(r)
        rhs.append(value)

    # Work in normalised time sigma = s/h for conditioning, derivatives scale with h.
    for end, vals in ((0.0, left), (1.0, right)):
        if vals is None:
            cond(end, 1, 0.0)
            cond(end, 2, 0.0)
        else:
            cond(end, 0, vals[0])
            cond(end, 1, vals[1] * h)
            cond(end, 2, vals[2] * h * h)
    c = np.linalg.solve(np.array(rows), np.array(rhs))
    return c / h ** np.arange(deg + 1)


class _AngleTrack:
    """Continuous angle of a planar vector q(t); see the module docstring for the method."""

    _MAX_GRID = 400_001
    _MAX_STEP = 0.5  # rad between grid points

    def __init__(
        self,
        q_fn: Callable[[np.ndarray], np.ndarray],
        length: float,
        periodic: bool,
        eps_abs: float,
        eps_rel: float | None,
        fallback: float,
        what: str,
    ) -> None:
        self.periodic = periodic
        self.length = length
        self.fallback = fallback
        self.constant = False
        self.t_start = 0.0
        self.bridges: list[tuple[float, float, np.ndarray]] = []
        n = int(min(self._MAX_GRID, max(4001, math.ceil(length * 100.0) + 1)))
        shifted = False
        while True:
            tg = self.t_start + np.linspace(0.0, length, n)
            q = q_fn(tg)
            speed = np.hypot(q[:, 0], q[:, 1])
            peak = float(np.max(speed))
            if peak <= 1e-12:
                self.constant = True
                return
            eps = eps_abs if eps_rel is None else min(eps_abs, eps_rel * peak)
            moving = speed >= eps
            if not moving.any():
                self.constant = True
                return
            if periodic and not moving.all() and not shifted:
                # Start the lookup at a point where the angle is defined, so that every gap is
                # interior to one lap and bridged on both sides.
                self.t_start = float(tg[int(np.argmax(speed))])
                shifted = True
                continue
            raw = np.arctan2(q[:, 1], q[:, 0])
            runs = self._runs(moving)
            steps = [
                np.max(np.abs(np.diff(np.unwrap(raw[i0 : i1 + 1])))) for i0, i1 in runs if i1 > i0
            ]
            if steps and max(steps) > self._MAX_STEP and n < self._MAX_GRID:
                n = min(self._MAX_GRID, 2 * n - 1)
                continue
            break
        self.grid_t = tg
        psi_grid = np.empty(n)
        prev: float | None = None
        for i0, i1 in runs:
            u = np.unwrap(raw[i0 : i1 + 1])
            if prev is not None:
                u = u + TWO_PI * np.round((prev - u[0]) / TWO_PI)
            psi_grid[i0 : i1 + 1] = u
            prev = float(u[-1])
        self.grid_psi = psi_grid

        def exact(i: int) -> tuple[float, float, float]:
            t = tg[i : i + 1]
            qq = q_fn(t, derivs=True)  # type: ignore[call-arg]
            r, d1, d2 = _angle_derivs(*qq)
            val = float(r[0] + TWO_PI * np.round((psi_grid[i] - r[0]) / TWO_PI))
            return val, float(d1[0]), float(d2[0])

        gaps: list[tuple[int, int, bool, bool]] = []  # (i_a, i_b, left defined, right defined)
        if runs[0][0] > 0:
            gaps.append((0, runs[0][0], False, True))
        for (_, a_end), (b_start, _) in zip(runs[:-1], runs[1:], strict=True):
            gaps.append((a_end, b_start, True, True))
        if runs[-1][1] < n - 1:
            gaps.append((runs[-1][1], n - 1, True, False))
        if periodic and (runs[0][0] > 0 or runs[-1][1] < n - 1):
            raise ValueError(f"{what}: heading undefined at the start of a lap (internal error)")
        for i_a, i_b, has_left, has_right in gaps:
            ta, tb = float(tg[i_a]), float(tg[i_b])
            left = exact(i_a) if has_left else None
            right = exact(i_b) if has_right else None
            coeffs = _bridge_poly(tb - ta, left, right)
            self.bridges.append((ta, tb, coeffs))
            sl = slice(i_a, i_b + 1)
            psi_grid[sl] = np.polynomial.polynomial.polyval(tg[sl] - ta, coeffs)
        self.winding = TWO_PI * round((psi_grid[-1] - psi_grid[0]) / TWO_PI) if periodic else 0.0

    @staticmethod
    def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
        idx = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
        return [(int(a), int(b) - 1) for a, b in zip(idx[0::2], idx[1::2], strict=True)]

    def evaluate(
        self, ts: np.ndarray, q: np.ndarray, q1: np.ndarray, q2: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """psi, psi', psi'' at ``ts`` given q, q', q'' (n, 2) evaluated at ``ts``."""
        n = ts.shape[0]
        if self.constant:
            return np.full(n, self.fallback), np.zeros(n), np.zeros(n)
        if self.periodic:
            laps = np.floor((ts - self.t_start) / self.length)
            tm = ts - laps * self.length
            offset = laps * self.winding
            hold = np.zeros(n, dtype=bool)
        else:
            tm = np.clip(ts, 0.0, self.length)
            offset = np.zeros(n)
            hold = (ts < 0.0) | (ts > self.length)
        raw, d1, d2 = _angle_derivs(q, q1, q2)
        ref = np.interp(tm, self.grid_t, self.grid_psi) + offset
        psi = raw + TWO_PI * np.round((ref - raw) / TWO_PI)
        P = np.polynomial.polynomial
        for ta, tb, c in self.bridges:
            m = (tm >= ta) & (tm <= tb)
            if np.any(m):
                s = tm[m] - ta
                psi[m] = P.polyval(s, c) + offset[m]
                d1[m] = P.polyval(s, P.polyder(c))
                d2[m] = P.polyval(s, P.polyder(c, 2))
        if np.any(hold):
            d1 = np.where(hold, 0.0, d1)
            d2 = np.where(hold, 0.0, d2)
        return psi, d1, d2


# ----------------------------------------------------------------------------- yaw modes


class BoundYaw(ABC):
    """A yaw mode bound to one path."""

    @abstractmethod
    def evaluate(self, sample: PathSample) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """psi (rad, unwrapped), psi' (rad/s), psi'' (rad/s^2), each (n,)."""


class YawMode(ABC):
    """How the yaw reference follows from the position path."""

    @abstractmethod
    def bind(self, path: Path) -> BoundYaw:
        """Precompute what this mode needs for ``path`` (does not modify ``self``)."""


class _BoundFixed(BoundYaw):
    def __init__(self, yaw: float) -> None:
        self.yaw = yaw

    def evaluate(self, sample: PathSample) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = sample.t.shape[0]
        return np.full(n, self.yaw), np.zeros(n), np.zeros(n)


class YawFixed(YawMode):
    """Constant yaw ``yaw`` (rad, CCW from +x/east), psi' = psi'' = 0."""

    def __init__(self, yaw: float) -> None:
        self.yaw = _finite("yaw fixed", "yaw", yaw, "rad")

    def bind(self, path: Path) -> BoundYaw:
        return _BoundFixed(self.yaw)


class _BoundAnalytic(BoundYaw):
    def __init__(self, path: Path) -> None:
        self.path = path

    def evaluate(self, sample: PathSample) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        out = self.path.tangent_heading(sample.t)
        assert out is not None
        return out[0], out[1], out[2]


class _BoundTrack(BoundYaw):
    def __init__(self, track: _AngleTrack, qsel: Callable[[PathSample], tuple[np.ndarray, ...]]):
        self.track = track
        self.qsel = qsel

    def evaluate(self, sample: PathSample) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, q1, q2 = self.qsel(sample)
        return self.track.evaluate(sample.t, q, q1, q2)


def _track_length(path: Path) -> tuple[float, bool]:
    if path.period is not None:
        return float(path.period), True
    if path.duration is not None:
        return float(path.duration), False
    return 1.0, False  # constant path (Hover): any window


def _make_track(
    path: Path,
    qsel: Callable[[PathSample], tuple[np.ndarray, ...]],
    eps_abs: float,
    eps_rel: float,
    fallback: float,
    what: str,
) -> _BoundTrack:
    length, periodic = _track_length(path)

    def q_fn(ts: np.ndarray, derivs: bool = False):  # noqa: ANN202
        sel = qsel(path.evaluate(ts))
        return sel if derivs else sel[0]

    track = _AngleTrack(q_fn, length, periodic, eps_abs, eps_rel, fallback, what)
    return _BoundTrack(track, qsel)


class YawTangent(YawMode):
    """Yaw along the horizontal velocity: psi = atan2(y', x'), unwrapped, with exact psi', psi''.

    Where the horizontal speed is below ``min_speed`` (m/s) the heading is bridged smoothly
    (see the module docstring): held at rest at the start/end of a finite path (joining the
    heading the path will take / last took) and turned the short way through an interior stop.
    Raise ``min_speed`` to also bridge slow near-vertical legs, where the tangent of a small
    horizontal velocity can swing fast. ``fallback`` (rad, 0 if None) is used
    only if the path never reaches ``min_speed`` horizontally (Hover, vertical Line).
    """

    def __init__(self, fallback: float | None = None, min_speed: float = 0.05) -> None:
        self.fallback = (
            None if fallback is None else _finite("yaw tangent", "fallback", fallback, "rad")
        )
        self.min_speed = _positive("yaw tangent", "min_speed", min_speed, "m/s")

    def bind(self, path: Path) -> BoundYaw:
        if path.tangent_heading(np.zeros(1)) is not None:
            return _BoundAnalytic(path)
        return _make_track(
            path,
            lambda s: (s.v[:, :2], s.a[:, :2], s.j[:, :2]),
            self.min_speed,
            None,
            0.0 if self.fallback is None else self.fallback,
            "yaw tangent",
        )


class YawLookAt(YawMode):
    """Yaw pointing at ``point`` (ENU m, 2- or 3-vector; z ignored): psi = atan2(point - p).

    Unwrapped, exact psi', psi''. Within ``min_distance`` (m) of the point horizontally the
    heading is bridged smoothly (module docstring); ``fallback`` (rad, 0 if None) is used only
    if the path always sits on the point.
    """

    def __init__(
        self, point: Sequence[float], min_distance: float = 0.1, fallback: float | None = None
    ) -> None:
        self.point = _vec("yaw look_at", "point", point, sizes=(2, 3))[:2]
        self.min_distance = _positive("yaw look_at", "min_distance", min_distance, "m")
        self.fallback = (
            None if fallback is None else _finite("yaw look_at", "fallback", fallback, "rad")
        )

    def bind(self, path: Path) -> BoundYaw:
        pt = self.point
        return _make_track(
            path,
            lambda s: (pt[None, :] - s.p[:, :2], -s.v[:, :2], -s.a[:, :2]),
            self.min_distance,
            1.0,
            0.0 if self.fallback is None else self.fallback,
            "yaw look_at",
        )


# ----------------------------------------------------------------------------- trajectory


class Trajectory(Reference):
    """Reference eta_r = [p(t), psi(t)] from a :class:`Path` and a :class:`YawMode`.

    ``duration`` is the path's (one lap for periodic paths, None for Hover). Units: m, rad;
    eta_dot in m/s, rad/s; eta_ddot in m/s^2, rad/s^2; ENU, yaw CCW from +x, unwrapped.
    """

    def __init__(self, path: Path, yaw: YawMode) -> None:
        if not isinstance(path, Path):
            raise ValueError(f"trajectory: path must be a Path, got {type(path).__name__}")
        if not isinstance(yaw, YawMode):
            raise ValueError(f"trajectory: yaw must be a YawMode, got {type(yaw).__name__}")
        self.path = path
        self.yaw = yaw
        self.duration = path.duration
        self.period = path.period
        self._yaw = yaw.bind(path)
        # circles/helices with the tangent or a fixed yaw: rows written in one pass (the
        # common flight references; same numbers as the general evaluation below)
        self._one_pass = isinstance(path, Circle) and isinstance(
            self._yaw, _BoundAnalytic | _BoundFixed
        )
        self._fixed_yaw = float(self._yaw.yaw) if isinstance(self._yaw, _BoundFixed) else None

    def sample_many(self, ts: np.ndarray) -> RefBatch:
        ts = _times(ts)
        if self._one_pass:
            path = self.path
            assert isinstance(path, Circle)
            eta, ed, edd = path.reference_rows(ts, self._fixed_yaw)
            return RefBatch(t=ts, eta=eta, eta_dot=ed, eta_ddot=edd)
        s = self.path.evaluate(ts)
        psi, dpsi, ddpsi = self._yaw.evaluate(s)
        return RefBatch(
            t=ts,
            eta=np.column_stack([s.p, psi]),
            eta_dot=np.column_stack([s.v, dpsi]),
            eta_ddot=np.column_stack([s.a, ddpsi]),
        )


TRAJECTORY_KINDS: dict[str, type[Path]] = {
    "hover": Hover,
    "line": Line,
    "circle": Circle,
    "figure_eight": FigureEight,
    "helix": Helix,
    "waypoints": Waypoints,
}

YAW_KINDS: dict[str, type[YawMode]] = {
    "fixed": YawFixed,
    "tangent": YawTangent,
    "look_at": YawLookAt,
}


def _construct(ctx: str, cls: type, params: dict[str, object]) -> object:
    sig = inspect.signature(cls.__init__)
    accepted = [p for p in sig.parameters if p != "self"]
    unknown = sorted(set(params) - set(accepted))
    if unknown:
        raise ValueError(f"{ctx}: unknown parameter(s) {unknown}; accepted: {accepted}")
    missing = [
        name
        for name, p in sig.parameters.items()
        if name != "self" and p.default is inspect.Parameter.empty and name not in params
    ]
    if missing:
        raise ValueError(f"{ctx}: missing required parameter(s) {missing}")
    return cls(**params)


def make_trajectory(kind: str, yaw: YawMode | None, **params: object) -> Trajectory:
    """Build a :class:`Trajectory` from a kind name and the path's constructor keywords.

    ``kind`` in {"hover", "line", "circle", "figure_eight", "helix", "waypoints"}; ``yaw`` a
    :class:`YawMode` (None means ``YawFixed(0.0)``). Raises ValueError naming the bad kind or
    parameter.
    """
    if kind not in TRAJECTORY_KINDS:
        raise ValueError(
            f"unknown trajectory kind {kind!r}; expected one of {sorted(TRAJECTORY_KINDS)}"
        )
    if yaw is None:
        yaw = YawFixed(0.0)
    if not isinstance(yaw, YawMode):
        raise ValueError(
            f"{kind}: yaw must be a YawMode (YawFixed/YawTangent/YawLookAt), got {yaw!r}"
        )
    path = _construct(kind, TRAJECTORY_KINDS[kind], params)
    return Trajectory(path, yaw)  # type: ignore[arg-type]


def make_yaw(mode: str, **params: object) -> YawMode:
    """Build a :class:`YawMode`: ``mode`` in {"fixed", "tangent", "look_at"} + its keywords."""
    if mode not in YAW_KINDS:
        raise ValueError(f"unknown yaw mode {mode!r}; expected one of {sorted(YAW_KINDS)}")
    return _construct(f"yaw {mode}", YAW_KINDS[mode], params)  # type: ignore[return-value]
