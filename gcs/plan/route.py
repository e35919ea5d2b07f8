"""Clear routes around obstacles and free landing spots (pure geometry, ENU metres from home).

:class:`Airspace` is what a route must respect: the obstacles' *physical* radii plus a clearance
margin, the geofence box and the altitude limit. Every route returned here has been verified
edge by edge with the exact segment clearance of ``controller.clearance``: a returned route is
clear by construction of the check, not of the search; when the search finds nothing it returns
None and the caller says so (the engine then holds).

Route search (:func:`clear_route`): the straight segment if it is clear; otherwise the shortest
path (Dijkstra, Euclidean length) through a visibility graph whose nodes are the two end points
and, for every obstacle, a ring of :data:`RING_POINTS` points around it (a polygon that
circumscribes the obstacle inflated by the margin, so the ring's own edges keep the margin) at
the heights of both ends, and "over the top" nodes above every sphere (above both ends and on a
ring at that height) for a climb-over. Edges are kept only if clear; an edge that starts or ends
at an end point already inside the margin needs only to not get closer than that end point
(so a vehicle that is too close can still move away).

Landing (:func:`find_landing`): the straight descent below the start if it is clear; otherwise
the nearest free spot: rings of candidate spots every :data:`SPOT_STEP_M` m around the start
(inside the geofence shrunk by the margin), nearest ring first, each candidate's full column
(from the start's altitude to the ground) clear by the margin, and a clear route to the top of
that column at the start's altitude (straight, or around/over obstacles). With a named spot
(``[plan] land_at``) only that spot is tried.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controller.clearance import segments_clearance
from controller.obstacles import Obstacle, ObstacleShape

#: Points per ring around an obstacle in the route graph.
RING_POINTS = 12
#: Extra distance (m) beyond radius + margin for graph nodes (numerical headroom).
NODE_SLACK_M = 0.05
#: Lowest height (m) at which a route may move sideways (no skimming the ground).
MIN_LATERAL_ALT_M = 0.5
#: Radial step (m) of the free-landing-spot search.
SPOT_STEP_M = 0.1
#: Routes tried per ring of candidate spots before moving outwards.
SPOT_TRIES_PER_RING = 6


@dataclass(frozen=True)
class Airspace:
    """Obstacles (physical radius counts), ``margin`` (m) kept from every surface, geofence box
    ``fence_min``/``fence_max`` (ENU m) and ``max_altitude`` (m above home)."""

    obstacles: tuple[Obstacle, ...]
    margin: float
    fence_min: np.ndarray
    fence_max: np.ndarray
    max_altitude: float

    @property
    def ceiling(self) -> float:
        """Highest allowed z (m): the lower of the geofence top and the altitude limit."""
        return float(min(self.fence_max[2], self.max_altitude))

    def clearance(self, p: np.ndarray) -> float:
        """Smallest clearance (m) of point ``p`` (3,) to any obstacle's surface (inf if none)."""
        if not self.obstacles:
            return math.inf
        return min(float(ob.clearance(np.asarray(p, dtype=float))) for ob in self.obstacles)

    def node_ok(self, p: np.ndarray) -> bool:
        """May a planned waypoint sit at ``p``: inside the geofence shrunk by the margin
        horizontally, between :data:`MIN_LATERAL_ALT_M` and the ceiling minus the margin, and
        at least the margin from every obstacle."""
        m = self.margin
        return bool(
            self.fence_min[0] + m <= p[0] <= self.fence_max[0] - m
            and self.fence_min[1] + m <= p[1] <= self.fence_max[1] - m
            and MIN_LATERAL_ALT_M <= p[2] <= self.ceiling - m
            and self.clearance(p) >= m
        )

    def edges_clearance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Smallest clearance (m) of each straight edge a[i] -> b[i] ((m, 3)) to any obstacle."""
        a = np.atleast_2d(a)
        out = np.full(a.shape[0], np.inf)
        for ob in self.obstacles:
            out = np.minimum(out, segments_clearance(a, np.atleast_2d(b), ob).clearance)
        return out

    def path_clear(
        self, points: np.ndarray, relax_start: bool = True, relax_end: bool = False
    ) -> bool:
        """Is the polyline ``points`` ((n, 3)) clear: every edge keeps the margin, except that
        the first edge (``relax_start``: we are already there) and the last edge
        (``relax_end``: a target we must reach) need only not get closer than that end point."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        if pts.shape[0] < 2:
            return relax_start or self.clearance(pts[0]) >= self.margin
        cl = self.edges_clearance(pts[:-1], pts[1:])
        thr = np.full(cl.shape, self.margin)
        if relax_start:
            thr[0] = min(thr[0], self.clearance(pts[0]) - 1e-9)
        if relax_end:
            thr[-1] = min(thr[-1], self.clearance(pts[-1]) - 1e-9)
        return bool(np.all(cl >= thr))


def _rings(space: Airspace, levels: Sequence[float]) -> list[np.ndarray]:
    n = RING_POINTS
    ang = 2.0 * math.pi * np.arange(n) / n
    out: list[np.ndarray] = []
    for ob in space.obstacles:
        rho = (ob.radius + space.margin + NODE_SLACK_M) / math.cos(math.pi / n)
        c = np.asarray(ob.center, dtype=float)
        for z in levels:
            out.extend(
                np.array([c[0] + rho * math.cos(t), c[1] + rho * math.sin(t), z]) for t in ang
            )
    return out


def clear_route(
    a: Sequence[float], b: Sequence[float], space: Airspace, relax_end: bool = False
) -> np.ndarray | None:
    """The shortest clear route from ``a`` to ``b`` (ENU m) found (module docstring), as
    waypoints ((k, 3), first a, last b), or None if none was found. Edges leaving ``a`` need
    only not approach an obstacle (we are already there); so do edges reaching ``b`` if
    ``relax_end`` (a target that must be reached even if it is inside the margin)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    straight = np.stack([a, b])
    if space.path_clear(straight, relax_start=True, relax_end=relax_end):
        return straight
    if not space.obstacles:
        return None
    tops = [
        float(ob.center[2]) + ob.radius + space.margin + NODE_SLACK_M
        for ob in space.obstacles
        if ob.shape == ObstacleShape.SPHERE
    ]
    levels = sorted({float(a[2]), float(b[2]), *tops})
    cand = _rings(space, levels)
    for z in tops:
        cand.append(np.array([a[0], a[1], z]))
        cand.append(np.array([b[0], b[1], z]))
    nodes = [a, b] + [p for p in cand if space.node_ok(p)]
    pts = np.stack(nodes)
    n = pts.shape[0]
    ii, jj = np.triu_indices(n, k=1)
    cl = space.edges_clearance(pts[ii], pts[jj])
    ca, cb = space.clearance(a), space.clearance(b)
    thr = np.full(cl.shape, space.margin)
    touches_a = (ii == 0) | (jj == 0)
    touches_b = (ii == 1) | (jj == 1)
    thr[touches_a] = np.minimum(thr[touches_a], ca - 1e-9)
    if relax_end:
        thr[touches_b] = np.minimum(thr[touches_b], cb - 1e-9)
    ok = cl >= thr
    length = np.linalg.norm(pts[ii] - pts[jj], axis=1)
    adj: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    for i, j, w in zip(ii[ok], jj[ok], length[ok], strict=True):
        adj[int(i)].append((int(j), float(w)))
        adj[int(j)].append((int(i), float(w)))
    dist = [math.inf] * n
    prev = [-1] * n
    dist[0] = 0.0
    heap = [(0.0, 0)]
    while heap:
        d, i = heapq.heappop(heap)
        if d > dist[i]:
            continue
        if i == 1:
            break
        for j, w in adj[i]:
            if d + w < dist[j]:
                dist[j], prev[j] = d + w, i
                heapq.heappush(heap, (d + w, j))
    if not math.isfinite(dist[1]):
        return None
    order = [1]
    while order[-1] != 0:
        order.append(prev[order[-1]])
    return pts[order[::-1]]


@dataclass(frozen=True)
class LandingRoute:
    """A clear way down: ``waypoints`` ((k, 3), ENU m) from the start to the touchdown point
    (the last one, z = 0), the touchdown ``spot`` (x, y) and whether it ``moved`` from the
    point below the start."""

    waypoints: np.ndarray
    spot: tuple[float, float]
    moved: bool


def column_clearance(xy: np.ndarray, z_top: float, space: Airspace) -> np.ndarray:
    """Smallest clearance (m) of the vertical columns from (x, y, z_top) down to (x, y, 0),
    for each row of ``xy`` ((m, 2))."""
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    top = np.column_stack([xy, np.full(xy.shape[0], z_top)])
    bottom = np.column_stack([xy, np.zeros(xy.shape[0])])
    return space.edges_clearance(top, bottom)


def find_landing(
    start: Sequence[float], space: Airspace, land_at: Sequence[float] | None = None
) -> LandingRoute | None:
    """A clear landing from ``start`` (ENU m): the straight descent, or the nearest free spot
    reached by a clear route at the start's altitude (module docstring); with ``land_at``
    ([x, y] ENU m) only that spot. None if there is none."""
    p = np.asarray(start, dtype=float)
    z = float(p[2])

    def via(xy: np.ndarray) -> np.ndarray | None:
        top = np.array([xy[0], xy[1], z])
        bottom = np.array([xy[0], xy[1], 0.0])
        if space.clearance(bottom) < space.margin:
            return None  # the touchdown point itself must keep the margin
        if float(np.hypot(*(top[:2] - p[:2]))) < 1e-9:
            down = np.stack([p, bottom])
            return down if space.path_clear(down) else None
        if float(column_clearance(xy, z, space)[0]) < space.margin:
            return None
        route = clear_route(p, top, space)
        return None if route is None else np.vstack([route, bottom[None, :]])

    if land_at is not None:
        xy = np.asarray(land_at, dtype=float)
        wp = via(xy)
        moved = bool(np.hypot(*(xy - p[:2])) > 1e-9)
        return None if wp is None else LandingRoute(wp, (float(xy[0]), float(xy[1])), moved)
    wp = via(p[:2])
    if wp is not None:
        return LandingRoute(wp, (float(p[0]), float(p[1])), False)
    m = space.margin
    lo = space.fence_min[:2] + m
    hi = space.fence_max[:2] - m
    r_max = float(np.max(np.abs(np.concatenate([hi - p[:2], p[:2] - lo])))) * math.sqrt(2.0)
    for k in range(1, int(math.ceil(r_max / SPOT_STEP_M)) + 1):
        r = k * SPOT_STEP_M
        n = max(8, int(math.ceil(2.0 * math.pi * r / SPOT_STEP_M)))
        ang = 2.0 * math.pi * np.arange(n) / n
        xy = p[:2][None, :] + r * np.column_stack([np.cos(ang), np.sin(ang)])
        inside = np.all((xy >= lo) & (xy <= hi), axis=1)
        xy = xy[inside]
        if xy.shape[0] == 0:
            continue
        cl = column_clearance(xy, z, space)
        good = np.flatnonzero(cl >= m)
        for i in good[np.argsort(-cl[good])][:SPOT_TRIES_PER_RING]:
            route = clear_route(p, np.array([xy[i, 0], xy[i, 1], z]), space)
            if route is not None:
                wp = np.vstack([route, np.array([[xy[i, 0], xy[i, 1], 0.0]])])
                return LandingRoute(wp, (float(xy[i, 0]), float(xy[i, 1])), True)
    return None
