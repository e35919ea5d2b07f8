"""The flight as checked segments (:mod:`gcs.plan.flight` plans them phase by phase): a
:class:`Segment` of the flight (ENU m from home, s from the start of its phase), its closest
approach to every obstacle (:func:`check_segment`: a :class:`Hit`) and to the geofence and
ceiling (:func:`check_fence`: a :class:`FenceHit`), the :class:`Finding` lines and a phase's
:class:`PhaseResult`; and the helpers that build columns and timed routes."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from controller.clearance import polyline_clearance
from gcs.mission import Mission
from gcs.plan.feasibility import speed_limits
from gcs.plan.route import Airspace

#: Nominal horizontal speed (m/s) of planned detours and landing transits (capped by the
#: vehicle's steady-state speed).
ROUTE_SPEED_M_S = 0.5

PHASES = ("takeoff", "transit", "tracking", "hold", "landing", "abort")


@dataclass(frozen=True)
class Segment:
    """A piece of the flight: vertices ``p`` ((n, 3), ENU m) at times ``t`` ((n,), s from the
    start of the phase), and ``how`` the station flies it (one line). ``grounded``: the
    segment starts or ends on the ground (the geofence floor is not tested there)."""

    phase: str
    how: str
    t: np.ndarray
    p: np.ndarray
    grounded: bool = False

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    @property
    def waypoints(self) -> list[tuple[float, float, float]]:
        """The vertices as plain tuples (for a route: the corners to fly through)."""
        return [(float(a), float(b), float(c)) for a, b, c in self.p]


@dataclass(frozen=True)
class Hit:
    """Closest approach of a segment to one obstacle: clearance (m) to its physical surface
    (negative inside), where (ENU m) and when (s from the start of the phase)."""

    obstacle: str
    radius_m: float
    clearance_m: float
    point: tuple[float, float, float]
    t: float


@dataclass(frozen=True)
class FenceHit:
    """Closest approach of a segment to the geofence/ceiling: distance (m, negative outside)
    to ``face`` (``x min`` .. ``ceiling``, ``ground``), where and when."""

    face: str
    distance_m: float
    point: tuple[float, float, float]
    t: float


class FindingSeverity(StrEnum):
    """How a plan finding counts: a warning refuses only under ``--strict``."""

    WARNING = "warning"
    ERROR = "error"


@dataclass(frozen=True)
class Finding:
    """A warning or an error: ``severity`` (given as a member or its string), ``phase`` and
    one line."""

    severity: FindingSeverity
    phase: str
    text: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "severity", FindingSeverity(self.severity))

    def line(self) -> str:
        return f"{self.severity.upper()}: {self.phase}: {self.text}"


@dataclass
class PhaseResult:
    """One phase: the ``nominal`` segment (as today's engine flies it) and its closest
    approaches, and the ``planned`` segment to fly (the nominal one when clear, a clear
    alternative when ``rerouted``, None when blocked with no alternative)."""

    phase: str
    nominal: Segment
    hits: list[Hit]
    fence: list[FenceHit]
    planned: Segment | None
    planned_hits: list[Hit] = field(default_factory=list)
    rerouted: bool = False
    blocked: bool = False
    findings: list[Finding] = field(default_factory=list)
    note: str = ""
    predicted: Segment | None = None  # tracking: the predicted flight, when it was needed
    predicted_hits: list[Hit] = field(default_factory=list)

    @property
    def worst(self) -> Hit | None:
        return min(self.hits, key=lambda h: h.clearance_m) if self.hits else None

    @property
    def planned_worst(self) -> Hit | None:
        hits = self.planned_hits if self.rerouted else self.hits
        return min(hits, key=lambda h: h.clearance_m) if hits else None


def airspace_of(mission: Mission) -> Airspace:
    """The mission's obstacles, clearance margin, geofence and altitude limit."""
    s = mission.safety
    return Airspace(
        tuple(mission.obstacles),
        float(mission.plan.clearance_margin),
        np.asarray(s.geofence_min, dtype=float),
        np.asarray(s.geofence_max, dtype=float),
        float(s.max_altitude),
    )


def check_segment(seg: Segment, space: Airspace) -> list[Hit]:
    """Exact closest approach of ``seg`` (its polyline) to every obstacle."""
    hits = []
    for ob in space.obstacles:
        pc = polyline_clearance(seg.p, seg.t, ob)
        hits.append(Hit(ob.name, ob.radius, pc.clearance, pc.point, pc.t))
    return hits


def check_fence(seg: Segment, space: Airspace) -> list[FenceHit]:
    """Closest approach of ``seg``'s vertices (the box is convex, so vertices suffice) to each
    geofence face, the ceiling (lower of geofence top and max_altitude) and, for airborne
    segments, the geofence floor and the ground z = 0; nearest first."""
    p = seg.p
    lo, hi = space.fence_min, space.fence_max
    cols = [
        ("x min", p[:, 0] - lo[0]),
        ("x max", hi[0] - p[:, 0]),
        ("y min", p[:, 1] - lo[1]),
        ("y max", hi[1] - p[:, 1]),
        ("ceiling", space.ceiling - p[:, 2]),
    ]
    if not seg.grounded:
        cols.append(("z min", p[:, 2] - lo[2]))
        cols.append(("ground", p[:, 2]))
    out = []
    for face, d in cols:
        i = int(np.argmin(d))
        pt = (float(p[i, 0]), float(p[i, 1]), float(p[i, 2]))
        out.append(FenceHit(face, float(d[i]), pt, float(seg.t[i])))
    return sorted(out, key=lambda f: f.distance_m)


def _fmt_p(p: tuple[float, float, float] | np.ndarray) -> str:
    return f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})"


def describe_hit(h: Hit, margin: float) -> str:
    """'passes 0.40 m inside 'ball' (radius 0.50 m) at (x, y, z), t = 1.23 s' and the like."""
    if h.clearance_m < 0:
        how = f"passes {-h.clearance_m:.2f} m inside '{h.obstacle}' (radius {h.radius_m:.2f} m)"
    else:
        how = (
            f"passes {h.clearance_m:.2f} m from the surface of '{h.obstacle}' "
            f"(radius {h.radius_m:.2f} m), less than the margin {margin:.2f} m"
        )
    return f"{how} at {_fmt_p(h.point)}, t = {h.t:.2f} s"


def _timed(points: np.ndarray, speed_h: float, speed_v: float) -> np.ndarray:
    """Vertex times (s) of a route flown leg by leg: each leg takes the longer of its
    horizontal length / ``speed_h`` and its height change / ``speed_v``."""
    d = np.diff(points, axis=0)
    legs = np.maximum(np.hypot(d[:, 0], d[:, 1]) / speed_h, np.abs(d[:, 2]) / speed_v)
    return np.concatenate([[0.0], np.cumsum(legs)])


def _speeds(mission: Mission) -> tuple[float, float]:
    lim = speed_limits(mission.vehicle.model)
    v = mission.vehicle
    speed_h = float(min(ROUTE_SPEED_M_S, lim[0], lim[1]))
    speed_v = float(min(v.takeoff_speed, v.land_speed, lim[2]))
    return speed_h, speed_v


def _column(phase: str, how: str, xy: np.ndarray, z0: float, z1: float, speed: float) -> Segment:
    p = np.array([[xy[0], xy[1], z0], [xy[0], xy[1], z1]])
    return Segment(phase, how, np.array([0.0, abs(z1 - z0) / speed]), p, grounded=True)


def _route_segment(phase: str, how: str, wp: np.ndarray, mission: Mission,
                   grounded: bool = False) -> Segment:
    sh, sv = _speeds(mission)
    return Segment(phase, how, _timed(wp, sh, sv), wp, grounded=grounded)


def _blocked(hits: list[Hit], margin: float) -> list[Hit]:
    return sorted((h for h in hits if h.clearance_m < margin), key=lambda h: h.clearance_m)


def _route_text(wp: np.ndarray) -> str:
    return " -> ".join(_fmt_p(p) for p in wp)
