"""Continuous (unwrapped) angle of a planar vector along a path: what the tangent and look-at
yaw modes are made of.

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

import math
from collections.abc import Callable

import numpy as np

from controller.trajectories.base import TWO_PI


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


class AngleTrack:
    """Continuous angle of a planar vector q(t); see this module's docstring for the method."""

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
        """Build the lookup table of q_fn's angle over one ``length`` (s) from ``t_start``.

        ``q_fn(ts)`` gives q (n, 2) and ``q_fn(ts, derivs=True)`` gives (q, q', q''). The angle
        is undefined where |q| < min(eps_abs, eps_rel * max |q|) (eps_abs alone if eps_rel is
        None); ``fallback`` (rad) is the angle if it is undefined everywhere. ``what`` names
        the yaw mode in errors."""
        self.periodic = periodic
        self.length = length
        self.fallback = fallback
        self.constant = False
        self.t_start = 0.0
        self.bridges: list[tuple[float, float, np.ndarray]] = []
        grid = self._sample(q_fn, eps_abs, eps_rel)
        if grid is None:
            self.constant = True
            return
        tg, raw, runs = grid
        self.grid_t = tg
        self.grid_psi = self._unwrap_runs(raw, runs)
        self._bridge_gaps(q_fn, runs, what)
        psi_grid = self.grid_psi
        self.winding = TWO_PI * round((psi_grid[-1] - psi_grid[0]) / TWO_PI) if periodic else 0.0

    def _sample(
        self, q_fn: Callable[[np.ndarray], np.ndarray], eps_abs: float, eps_rel: float | None
    ) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]]] | None:
        """The grid times (s), the raw atan2 angle on them and the runs of grid indices where
        the angle is defined, on a grid refined until no step within a run exceeds
        ``_MAX_STEP``; None if the angle is defined nowhere. A periodic lap with a gap starts
        (``t_start``) where |q| peaks."""
        length = self.length
        n = int(min(self._MAX_GRID, max(4001, math.ceil(length * 100.0) + 1)))
        shifted = False
        while True:
            tg = self.t_start + np.linspace(0.0, length, n)
            q = q_fn(tg)
            speed = np.hypot(q[:, 0], q[:, 1])
            peak = float(np.max(speed))
            if peak <= 1e-12:
                return None
            eps = eps_abs if eps_rel is None else min(eps_abs, eps_rel * peak)
            moving = speed >= eps
            if not moving.any():
                return None
            if self.periodic and not moving.all() and not shifted:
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
            return tg, raw, runs

    @staticmethod
    def _unwrap_runs(raw: np.ndarray, runs: list[tuple[int, int]]) -> np.ndarray:
        """The angle (rad) unwrapped along each run, each run on the 2*pi branch nearest the
        end of the one before; entries between runs are left for the bridges."""
        psi_grid = np.empty(raw.shape[0])
        prev: float | None = None
        for i0, i1 in runs:
            u = np.unwrap(raw[i0 : i1 + 1])
            if prev is not None:
                u = u + TWO_PI * np.round((prev - u[0]) / TWO_PI)
            psi_grid[i0 : i1 + 1] = u
            prev = float(u[-1])
        return psi_grid

    def _bridge_gaps(
        self, q_fn: Callable[[np.ndarray], np.ndarray], runs: list[tuple[int, int]], what: str
    ) -> None:
        """Fill every gap between runs of ``grid_psi`` with a bridge polynomial (quintic
        between two runs, quartic at rest at a finite path's start or end) and record it in
        ``bridges`` as (t_a, t_b, coefficients)."""
        tg, psi_grid = self.grid_t, self.grid_psi
        n = tg.shape[0]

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
        if self.periodic and (runs[0][0] > 0 or runs[-1][1] < n - 1):
            raise ValueError(f"{what}: heading undefined at the start of a lap (internal error)")
        for i_a, i_b, has_left, has_right in gaps:
            ta, tb = float(tg[i_a]), float(tg[i_b])
            left = exact(i_a) if has_left else None
            right = exact(i_b) if has_right else None
            coeffs = _bridge_poly(tb - ta, left, right)
            self.bridges.append((ta, tb, coeffs))
            sl = slice(i_a, i_b + 1)
            psi_grid[sl] = np.polynomial.polynomial.polyval(tg[sl] - ta, coeffs)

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
