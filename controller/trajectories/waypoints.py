"""The waypoint spline: a piecewise septic polynomial through a list of points (ENU m), at rest
at both ends, its segment times from a trapezoidal speed profile scaled to the speed and
acceleration limits."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from controller.trajectories.base import Path, PathSample, poly_derivs
from controller.trajectories.checks import as_times, positive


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
        self.max_speed = positive(ctx, "max_speed", max_speed, "m/s")
        self.max_accel = (
            None if max_accel is None else positive(ctx, "max_accel", max_accel, "m/s^2")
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
        d1 = poly_derivs(np.moveaxis(coeffs, 1, 0), 2)  # each (8-k, m, 3)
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
            for k, c in enumerate(poly_derivs(np.moveaxis(coeffs, 1, 0), 3))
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
        ts = as_times(ts)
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
