"""Clearance of straight segments and polylines to obstacles (pure geometry, ENU metres).

An obstacle (``controller.obstacles.Obstacle``) is a sphere (centre c, physical radius r) or a
vertical, infinitely tall cylinder (axis through c, radius r). The *clearance* of a point is its
distance to the physical surface (negative inside); the clearance of a straight segment [a, b]
is the minimum over the segment, found exactly from the closest point of the segment to the
centre (3-D for a sphere) or to the axis (horizontal only, for a cylinder):

    s* = clip(((c - a) . (b - a)) / |b - a|^2, 0, 1),  clearance = |a + s*(b - a) - c| - r

A polyline (vertices p_0..p_n, e.g. a densely sampled reference) is the union of its edges, so
its clearance is exact for the polyline. Distance to a convex set is convex along a line, so a
segment whose minimum clearance equals its start clearance never approaches the obstacle.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controller.obstacles import Obstacle, ObstacleShape


@dataclass(frozen=True)
class SegmentClearance:
    """Minimum clearance of each edge: ``clearance`` (m, (m,)), the closest point on the edge
    (``point`` (m, 3), ENU m) and its fraction ``s`` along the edge ((m,), 0 = start)."""

    clearance: np.ndarray
    point: np.ndarray
    s: np.ndarray


def segments_clearance(a: np.ndarray, b: np.ndarray, obstacle: Obstacle) -> SegmentClearance:
    """Exact minimum clearance of the straight edges a[i] -> b[i] (each (m, 3), ENU m) to the
    physical surface of ``obstacle``."""
    a = np.atleast_2d(np.asarray(a, dtype=float))
    b = np.atleast_2d(np.asarray(b, dtype=float))
    c = np.asarray(obstacle.center, dtype=float)
    d = b - a
    w = c[None, :] - a
    if obstacle.shape == ObstacleShape.CYLINDER:
        d_h, w_h = d.copy(), w.copy()
        d_h[:, 2] = 0.0
        w_h[:, 2] = 0.0
    else:
        d_h, w_h = d, w
    dd = np.einsum("ij,ij->i", d_h, d_h)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(dd > 0.0, np.einsum("ij,ij->i", w_h, d_h) / np.where(dd > 0, dd, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    point = a + s[:, None] * d
    off = point - c[None, :]
    if obstacle.shape == ObstacleShape.CYLINDER:
        off[:, 2] = 0.0
    return SegmentClearance(np.linalg.norm(off, axis=1) - obstacle.radius, point, s)


@dataclass(frozen=True)
class PolylineClearance:
    """Minimum clearance of a polyline to one obstacle: ``clearance`` (m, negative inside),
    where (``point``, ENU m), at which interpolated time ``t`` (s) and on which edge
    (``edge``, index of the start vertex)."""

    clearance: float
    point: tuple[float, float, float]
    t: float
    edge: int


def polyline_clearance(
    points: np.ndarray, times: np.ndarray | Sequence[float], obstacle: Obstacle
) -> PolylineClearance:
    """Exact minimum clearance of the polyline ``points`` ((n, 3), ENU m; n >= 1) with vertex
    times ``times`` ((n,), s) to ``obstacle``; a single vertex is a point."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    t = np.asarray(times, dtype=float).reshape(-1)
    if p.shape[0] != t.shape[0]:
        raise ValueError(f"points ({p.shape[0]}) and times ({t.shape[0]}) differ in length")
    if p.shape[0] == 1:
        a, b, ta, tb = p, p, t, t
    else:
        a, b, ta, tb = p[:-1], p[1:], t[:-1], t[1:]
    res = segments_clearance(a, b, obstacle)
    i = int(np.argmin(res.clearance))
    pt = res.point[i]
    return PolylineClearance(
        float(res.clearance[i]),
        (float(pt[0]), float(pt[1]), float(pt[2])),
        float(ta[i] + res.s[i] * (tb[i] - ta[i])),
        i,
    )


def column_clear_height(x: float, y: float, z_top: float, obstacle: Obstacle,
                        margin: float) -> float:
    """Highest z in [0, z_top] (m) such that the vertical column from (x, y, 0) up to z keeps
    ``margin`` (m) from ``obstacle``'s physical surface: ``z_top`` if the whole column does,
    -inf if even the ground point does not."""
    c = np.asarray(obstacle.center, dtype=float)
    reach = obstacle.radius + margin
    d_h = float(np.hypot(x - c[0], y - c[1]))
    if d_h >= reach:
        return float(z_top)
    if obstacle.shape == ObstacleShape.CYLINDER:
        return float("-inf")
    half = float(np.sqrt(reach * reach - d_h * d_h))
    bottom, top = c[2] - half, c[2] + half
    if top <= 0.0:
        return float(z_top)  # below ground: never met
    if bottom <= 0.0:
        return float("-inf")
    return float(min(z_top, bottom))
