"""A route of straight legs, each flown rest to rest, with a hold at any waypoint.

This is how a mission planner's waypoint list (QGroundControl, Mission Planner) is flown by
the NMPC: leg i is :class:`controller.trajectories.Line` from point i to point i + 1 at its own
peak speed (septic rest-to-rest time scaling: velocity, acceleration and jerk zero at both
ends, so the reference is C^3 everywhere and stops exactly on every waypoint), and the
reference holds ``holds[i]`` seconds at point i before leaving it (a NAV_WAYPOINT hold time,
a NAV_LOITER_TIME). Frames and units: ENU metres, seconds, m/s. Pure math.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from controller.trajectories import Line, Path, PathSample
from controller.trajectories.checks import as_times


class Legs(Path):
    """Straight legs through ``points`` ((n, 3), ENU m, n >= 2; consecutive points distinct),
    leg i at peak speed ``speeds[i]`` (m/s, n - 1 entries), holding ``holds[i]`` s at point
    i (n entries, >= 0; the hold at the last point is part of ``duration``). Before t = 0 and
    after ``duration`` the path rests at its first and last point."""

    def __init__(self, points: Sequence[Sequence[float]], speeds: Sequence[float],
                 holds: Sequence[float] | None = None) -> None:
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
            raise ValueError(f"route: points must be >= 2 3-vectors (m), got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("route: points must have finite entries")
        n = pts.shape[0]
        sp = np.asarray(speeds, dtype=float)
        if sp.shape != (n - 1,) or not np.all(np.isfinite(sp)) or np.any(sp <= 0):
            raise ValueError(f"route: speeds must be {n - 1} numbers > 0 (m/s), got {list(sp)}")
        hd = np.zeros(n) if holds is None else np.asarray(holds, dtype=float)
        if hd.shape != (n,) or not np.all(np.isfinite(hd)) or np.any(hd < 0):
            raise ValueError(f"route: holds must be {n} numbers >= 0 (s), got {list(hd)}")
        for i in range(n - 1):
            if float(np.linalg.norm(pts[i + 1] - pts[i])) <= 1e-9:
                raise ValueError(f"route: points {i} and {i + 1} coincide")
        self.points, self.speeds, self.holds = pts, sp, hd
        self.lines = [Line(pts[i], pts[i + 1], max_speed=float(sp[i])) for i in range(n - 1)]
        # piece k: (start time, kind, index): a hold at point i, or leg i
        starts: list[float] = []
        t = 0.0
        for i in range(n):
            starts.append(t)
            t += float(hd[i])
            if i < n - 1:
                starts.append(t)
                t += float(self.lines[i].duration)
        self._starts = np.asarray(starts)
        self.duration = t
        self.period = None

    def leg_times(self) -> list[tuple[float, float]]:
        """(start, end) reference time (s) of each leg, in order."""
        return [(float(self._starts[2 * i + 1]),
                 float(self._starts[2 * i + 1] + self.lines[i].duration))
                for i in range(len(self.lines))]

    def evaluate(self, ts: np.ndarray) -> PathSample:
        ts = as_times(ts)
        n = ts.shape[0]
        p = np.tile(self.points[0], (n, 1))
        v, a, j = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        for i, line in enumerate(self.lines):
            t0 = float(self._starts[2 * i + 1])
            after = ts >= t0
            p[after] = self.points[i]  # resting at point i from its hold on
            sel = after & (ts <= t0 + float(line.duration))
            if np.any(sel):
                s = line.evaluate(ts[sel] - t0)
                p[sel], v[sel], a[sel], j[sel] = s.p, s.v, s.a, s.j
            done = ts > t0 + float(line.duration)
            p[done] = self.points[i + 1]
        return PathSample(ts, p, v, a, j)
