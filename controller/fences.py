"""Horizontal geofences: inclusion/exclusion polygons and circles (pure geometry, ENU metres).

A fence is a vertical prism over a polygon (vertices (n, 2), x east, y north) or a vertical
cylinder over a circle (centre (2,), radius m), as QGroundControl and PX4 draw them. An
*inclusion* fence must contain the vehicle, an *exclusion* fence must not. The one number
everything else uses is the **margin** of a point to a fence: its horizontal distance (m) to
the fence's boundary, positive on the allowed side (inside an inclusion, outside an
exclusion), negative on the forbidden side. Altitude limits are not here (the mission's
``max_altitude`` and geofence box).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np


class FenceKind(StrEnum):
    """Which side of the boundary is allowed."""

    INCLUSION = "inclusion"
    EXCLUSION = "exclusion"


@dataclass(frozen=True)
class Fence:
    """One fence: ``kind``, a ``polygon`` ((n, 2) ENU m, n >= 3, simple) or a circle
    (``center`` (2,) ENU m, ``radius`` m > 0), and a ``name`` for messages."""

    kind: FenceKind
    name: str
    polygon: np.ndarray | None = None
    center: np.ndarray | None = None
    radius: float = 0.0

    def margin(self, xy: np.ndarray) -> np.ndarray:
        """Signed horizontal margin (m) of points ``xy`` ((m, 2) or (2,)): positive on the
        allowed side (module docstring)."""
        pts = np.atleast_2d(np.asarray(xy, dtype=float))
        if self.polygon is None:
            inside_d = self.radius - np.hypot(*(pts - self.center).T)
        else:
            d = _distance_to_edges(pts, self.polygon)
            inside_d = np.where(point_in_polygon(pts, self.polygon), d, -d)
        return inside_d if self.kind == FenceKind.INCLUSION else -inside_d

    def segment_margin(self, a: np.ndarray, b: np.ndarray, step_m: float = 0.05
                       ) -> tuple[float, np.ndarray]:
        """Smallest margin (m) along the straight segment ``a`` -> ``b`` ((2,) each) and where
        it is: the segment sampled every ``step_m`` m plus its end points, and, if it crosses
        the boundary, at most 0 (a crossing is never missed between samples)."""
        a, b = np.asarray(a, dtype=float)[:2], np.asarray(b, dtype=float)[:2]
        n = max(2, int(math.ceil(float(np.linalg.norm(b - a)) / step_m)) + 1)
        pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        m = self.margin(pts)
        i = int(np.argmin(m))
        worst = float(m[i])
        if worst > 0 and self.crosses(a, b):
            worst = 0.0
        return worst, pts[i]

    def crosses(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Does the segment ``a`` -> ``b`` touch or cross the boundary (exact)?"""
        a, b = np.asarray(a, dtype=float)[:2], np.asarray(b, dtype=float)[:2]
        if self.polygon is None:
            c, r = self.center, self.radius
            d_max = max(float(np.hypot(*(a - c))), float(np.hypot(*(b - c))))
            return _point_segment_distance(c, a, b) <= r <= d_max
        poly = self.polygon
        q = np.roll(poly, -1, axis=0)
        return any(segments_intersect(a, b, poly[i], q[i]) for i in range(len(poly)))

    def describe(self) -> str:
        """'inclusion polygon 'field' (5 vertices)' and the like."""
        shape = (f"polygon ({len(self.polygon)} vertices)" if self.polygon is not None
                 else f"circle (radius {self.radius:g} m)")
        return f"{self.kind} {shape} '{self.name}'"


def point_in_polygon(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule: which points ((m, 2)) are inside the polygon ((n, 2))."""
    x, y = pts[:, 0][:, None], pts[:, 1][:, None]
    x1, y1 = poly[:, 0][None, :], poly[:, 1][None, :]
    q = np.roll(poly, -1, axis=0)
    x2, y2 = q[:, 0][None, :], q[:, 1][None, :]
    straddle = (y1 > y) != (y2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
    hits = straddle & (x < x_cross)
    return (np.count_nonzero(hits, axis=1) % 2) == 1


def _distance_to_edges(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    a = poly[None, :, :]
    b = np.roll(poly, -1, axis=0)[None, :, :]
    p = pts[:, None, :]
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=2), 1e-300), 0, 1)
    closest = a + t[:, :, None] * ab
    return np.min(np.linalg.norm(p - closest, axis=2), axis=1)


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-300), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def _orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


def segments_intersect(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> bool:
    """Do the closed segments p1-p2 and q1-q2 (2-D) share a point (touching counts)?"""
    d1, d2 = _orient(q1, q2, p1), _orient(q1, q2, p2)
    d3, d4 = _orient(p1, p2, q1), _orient(p1, p2, q2)
    if ((d1 > 0 > d2) or (d1 < 0 < d2)) and ((d3 > 0 > d4) or (d3 < 0 < d4)):
        return True

    def on(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: float) -> bool:
        return d == 0 and min(a[0], b[0]) <= c[0] <= max(a[0], b[0]) and \
            min(a[1], b[1]) <= c[1] <= max(a[1], b[1])

    return on(q1, q2, p1, d1) or on(q1, q2, p2, d2) or on(p1, p2, q1, d3) or on(p1, p2, q2, d4)


def self_intersection(poly: np.ndarray) -> tuple[int, int] | None:
    """The first pair of non-adjacent edges (i, j) of the closed polygon ``poly`` ((n, 2))
    that touch or cross (edge i joins vertex i to i + 1), or None if the polygon is simple.
    Adjacent edges may only share their common vertex (a zero-length edge counts as a
    self-intersection)."""
    p = np.asarray(poly, dtype=float)
    n = len(p)
    for i in range(n):
        a1, a2 = p[i], p[(i + 1) % n]
        if np.all(a1 == a2):
            return (i, i)
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue  # adjacent: they share a vertex by construction
            if segments_intersect(a1, a2, p[j], p[(j + 1) % n]):
                return (i, j)
    return None
