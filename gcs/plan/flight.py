"""The whole flight as segments, each checked against obstacles, the geofence and the ceiling.

Frames and units: ENU metres from home (the take-off point, on the ground at z = 0), seconds.
Each segment's times are from the start of its phase (tracking: the reference time).

How the station flies a mission today (``gcs/engine/``), and so the nominal segments:

* ``takeoff``: the vertical column above home from the ground to ``[vehicle] takeoff_altitude``
  at ``takeoff_speed`` (turning to the reference's initial heading on the way), then Hold;
* ``transit``: there is no separate transit: the NMPC starts tracking at t = 0 from the hover
  at the take-off point, so the vehicle converges onto the (moving) reference from there. The
  plan predicts that path with :class:`ClosedLoop` (the mission's own NMPC, obstacle cost
  included, on the mission's model) until the position error falls below
  :data:`TRANSIT_TOL_M`; none when the reference starts at the take-off point;
* ``tracking``: the reference over the planned tracking time, sampled every
  :data:`TRACK_DT_S` s;
* ``hold``: where the reference ends, for ``[plan] hold_s``;
* ``landing``: straight down from there (PX4 AUTO.LAND) at ``land_speed``, or at
  ``[plan] land_at``: a straight transit at the hold altitude, then straight down.

Each segment is tested against every obstacle's physical radius plus ``[plan]
clearance_margin`` (:func:`check_segment`). Where take-off, transit or landing is blocked, a
clear alternative from ``gcs.plan.route`` is planned (waypoints + nominal timing at
:data:`ROUTE_SPEED_M_S`). Where the reference itself comes inside an obstacle's margin (the
paper's scenario: the NMPC's obstacle cost is meant to fly around it), the tracking flight is
predicted with :class:`ClosedLoop` and that prediction is judged; with the obstacle cost off,
or r_s not covering the margin, it is refused. Aborts (Hold, then land where the vehicle
stands) are analysed from points of the flight every :data:`ABORT_DT_S` s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from controller.clearance import column_clear_height, polyline_clearance
from controller.lyapunov import auxiliary_law, saturate
from controller.model import rk4_step
from gcs.mission import Mission
from gcs.plan.fence import check_fences
from gcs.plan.route import (
    MIN_LATERAL_ALT_M,
    Airspace,
    LandingRoute,
    clear_route,
    find_landing,
)

#: Sampling step (s) of the reference in the tracking segment.
TRACK_DT_S = 0.01
#: The predicted transit ends when the position error to the reference is below this (m).
TRANSIT_TOL_M = 0.1
#: Nominal horizontal speed (m/s) of planned detours and landing transits (capped by the
#: vehicle's steady-state speed).
ROUTE_SPEED_M_S = 0.5
#: Abort analysis: points of the flight this far apart in time (s); at most this many blocked
#: points get a full landing search.
ABORT_DT_S = 0.25
ABORT_MAX_SEARCHES = 60
#: Margin below the lowest obstacle reach when a blocked take-off column is left sideways (m).
TAKEOFF_EXIT_SLACK_M = 0.05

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


@dataclass(frozen=True)
class Finding:
    """A warning or an error: ``severity`` (``warning``|``error``), ``phase`` and one line."""

    severity: str
    phase: str
    text: str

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
    from gcs.plan.feasibility import speed_limits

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


class ClosedLoop:
    """The flight the plan predicts: the mission's own NMPC (as the engine builds it, obstacles
    included; the per-step deadline off so the prediction is deterministic) on the mission's
    model, zero-order hold over ``delta``, RK4 (4 sub-steps), exact state, no disturbance.
    If the NMPC cannot be built here, the certified fallback u = saturate(h(x)) stands in and
    ``note`` says so."""

    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        self.note = ""
        self._ctrl: object | None = None

    def _controller(self):  # noqa: ANN202 - an NmpcController or None (LBSC)
        if self._ctrl is None and not self.note:
            try:
                from controller.nmpc import NmpcController

                cfg = dataclasses.replace(self.mission.controller, deadline_s=None)
                self._ctrl = NmpcController(
                    self.mission.vehicle.model, cfg, list(self.mission.obstacles)
                )
            except Exception as exc:  # a missing compiler, a solver that will not build
                self.note = f"predicted under saturate(h(x)): the NMPC could not be built ({exc})"
        return self._ctrl

    def run(
        self, x0: np.ndarray, t_end: float, stop_tol: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Fly from state ``x0`` at reference time 0 until ``t_end`` (s), or until the position
        error to the reference falls below ``stop_tol`` (m): (times (n,) s, states (n, 8))."""
        m = self.mission
        model, gains, ref = m.vehicle.model, m.controller.gains, m.reference
        delta = float(m.controller.delta)
        ctrl = self._controller()
        if ctrl is not None and hasattr(ctrl, "reset"):
            ctrl.reset()
        x = np.asarray(x0, dtype=float).copy()
        ts, xs = [0.0], [x.copy()]
        for k in range(max(1, int(math.ceil(t_end / delta - 1e-9)))):
            t = k * delta
            if ctrl is not None:
                u = np.asarray(ctrl.step(x.copy(), t, ref).u, dtype=float)
            else:
                u = saturate(auxiliary_law(x, ref.sample(t), model, gains), model.u_max)
            x = rk4_step(x, u, delta, model, substeps=4)
            ts.append(t + delta)
            xs.append(x.copy())
            if not np.all(np.isfinite(x)):
                break
            if stop_tol is not None:
                err = float(np.linalg.norm(ref.sample(t + delta).eta[0:3] - x[0:3]))
                if err < stop_tol:
                    break
        return np.asarray(ts), np.asarray(xs)


# --------------------------------------------------------------------------- phases


def plan_takeoff(mission: Mission, space: Airspace) -> tuple[PhaseResult, np.ndarray, bool]:
    """The take-off column; returns (result, where the transit starts, column complete)."""
    alt = float(mission.vehicle.takeoff_altitude)
    speed = float(mission.vehicle.takeoff_speed)
    home = np.zeros(2)
    nominal = _column(
        "takeoff",
        f"vertical climb above home 0.00 -> {alt:.2f} m at {speed:.2f} m/s",
        home, 0.0, alt, speed,
    )
    hits = check_segment(nominal, space)
    res = PhaseResult("takeoff", nominal, hits, check_fence(nominal, space), nominal)
    top = np.array([0.0, 0.0, alt])
    bad = _blocked(hits, space.margin)
    if not bad:
        return res, top, True
    worst = bad[0]
    z_free, limiter = min(
        (column_clear_height(0.0, 0.0, alt, ob, space.margin), ob.name) for ob in space.obstacles
    )
    z_exit = z_free - TAKEOFF_EXIT_SLACK_M
    res.blocked = True
    if z_exit < MIN_LATERAL_ALT_M:
        res.planned = None
        where = (
            f"home itself is within the margin of '{limiter}'"
            if z_free == -math.inf
            else f"the column is clear only up to {z_free:.2f} m, below the "
            f"{MIN_LATERAL_ALT_M:.2f} m needed to leave it sideways"
        )
        res.findings.append(Finding(
            "error", "takeoff",
            f"the climb above home {describe_hit(worst, space.margin)}; {where}: "
            "no clear take-off",
        ))
        return res, top, False
    planned = _column(
        "takeoff", f"vertical climb above home 0.00 -> {z_exit:.2f} m (the column is blocked "
        f"above), then a planned transit", home, 0.0, z_exit, speed,
    )
    res.planned = planned
    res.planned_hits = check_segment(planned, space)
    res.rerouted = True
    res.findings.append(Finding(
        "warning", "takeoff",
        f"the climb above home {describe_hit(worst, space.margin)}; planned: climb to "
        f"{z_exit:.2f} m only and fly a clear transit from there",
    ))
    return res, np.array([0.0, 0.0, z_exit]), False


def plan_transit(mission: Mission, space: Airspace, start: np.ndarray,
                 column_complete: bool, loop: ClosedLoop) -> PhaseResult:
    """From the take-off's end to the reference's start (module docstring)."""
    ref0 = mission.reference.sample(0.0)
    goal = np.asarray(ref0.eta[0:3], dtype=float)
    alt = float(mission.vehicle.takeoff_altitude)
    top = np.array([0.0, 0.0, alt])
    if float(np.linalg.norm(goal - top)) <= TRANSIT_TOL_M:
        nominal = Segment(
            "transit", "none: the reference starts at the take-off point",
            np.array([0.0]), goal[None, :].copy(),
        )
        res = PhaseResult("transit", nominal, [], [], nominal, note="none")
    else:
        x0 = np.array([0.0, 0.0, alt, ref0.eta[3], 0.0, 0.0, 0.0, 0.0])
        ts, xs = loop.run(x0, float(mission.plan.track_duration_s), stop_tol=TRANSIT_TOL_M)
        ps = xs[:, 0:3]
        err = float(np.linalg.norm(mission.reference.sample(ts[-1]).eta[0:3] - ps[-1]))
        nominal = Segment(
            "transit",
            "NMPC convergence from the take-off point onto the moving reference ("
            + (loop.note or "predicted with the mission's NMPC") + ")",
            ts, ps,
        )
        res = PhaseResult(
            "transit", nominal, check_segment(nominal, space), check_fence(nominal, space),
            nominal,
        )
        if err >= TRANSIT_TOL_M:
            res.findings.append(Finding(
                "warning", "transit",
                f"the vehicle does not reach the reference within the tracking time "
                f"({err:.2f} m off at t = {ts[-1]:.1f} s, predicted)",
            ))
    bad = _blocked(res.hits, space.margin)
    if column_complete and not bad:
        return res
    # a planned transit: the take-off column was cut short, or the convergence is blocked
    res.blocked = bool(bad)
    wp = clear_route(start, goal, space, relax_end=True)
    why = (
        f"the convergence onto the reference {describe_hit(bad[0], space.margin)}"
        if bad else "the take-off column is blocked above"
    )
    if wp is None:
        res.planned = None
        res.blocked = True
        res.findings.append(Finding(
            "error", "transit",
            f"{why}, and no clear route from {_fmt_p(start)} to the reference's start "
            f"{_fmt_p(goal)} was found",
        ))
        return res
    planned = _route_segment(
        "transit", f"planned route to the reference's start, then tracking from t = 0: "
        f"{_route_text(wp)}", wp, mission,
    )
    res.planned = planned
    res.planned_hits = check_segment(planned, space)
    res.rerouted = True
    res.findings.append(Finding(
        "warning", "transit",
        f"{why}; planned: {_route_text(wp)} ({planned.duration_s:.1f} s), then tracking",
    ))
    return res


def plan_tracking(
    mission: Mission, space: Airspace, loop: ClosedLoop, x0: np.ndarray
) -> PhaseResult:
    """The reference over the tracking time. Where it comes inside an obstacle's margin:
    refused if the obstacle cost is off or r_s < radius + margin; otherwise the flight from
    state ``x0`` is predicted (:class:`ClosedLoop`) and judged: inside the physical radius
    refused, inside the margin a warning, clear of the margin a note."""
    T = float(mission.plan.track_duration_s)
    n = max(2, int(math.ceil(T / TRACK_DT_S)) + 1)
    ts = np.linspace(0.0, T, n)
    b = mission.reference.sample_many(ts)
    seg = Segment(
        "tracking", f"NMPC tracking of the {mission.trajectory_type} reference",
        ts, np.asarray(b.eta[:, 0:3], dtype=float),
    )
    res = PhaseResult("tracking", seg, check_segment(seg, space), check_fence(seg, space), seg)
    cost_on = bool(getattr(mission.controller, "obstacle_cost", True))
    by_name = {ob.name: ob for ob in space.obstacles}
    flown: dict[str, Hit] = {}
    for h in _blocked(res.hits, space.margin):
        ob = by_name[h.obstacle]
        what = f"the reference {describe_hit(h, space.margin)}"
        if not cost_on or ob.safety_radius < ob.radius + space.margin:
            why = (
                "the obstacle cost is off" if not cost_on
                else f"its r_s {ob.safety_radius:.2f} m < radius + margin "
                f"{ob.radius + space.margin:.2f} m, so the obstacle cost cannot keep the margin"
            )
            res.blocked = True
            res.findings.append(Finding("error", "tracking", f"{what}; {why}"))
            continue
        if res.predicted is None:
            pts, pxs = loop.run(x0, T)
            res.predicted = Segment(
                "tracking", "predicted flight (" + (loop.note or "the mission's NMPC on its "
                "model") + ")", pts, pxs[:, 0:3],
            )
            res.predicted_hits = check_segment(res.predicted, space)
            flown = {p.obstacle: p for p in res.predicted_hits}
        f = flown[h.obstacle]
        pred = f"the predicted flight {describe_hit(f, space.margin)}"
        if f.clearance_m < 0:
            res.blocked = True
            res.findings.append(Finding("error", "tracking", f"{what}; {pred}"))
        elif f.clearance_m < space.margin:
            res.findings.append(Finding("warning", "tracking", f"{what}; {pred}"))
        else:
            res.note = (
                f"the NMPC steers around: predicted min clearance {f.clearance_m:.2f} m to "
                f"'{f.obstacle}' at {_fmt_p(f.point)}, t = {f.t:.2f} s"
            )
    return res


def plan_hold(mission: Mission, space: Airspace) -> PhaseResult:
    """Holding where the reference ends for ``hold_s``: refused inside the margin."""
    T = float(mission.plan.track_duration_s)
    p = np.asarray(mission.reference.sample(T).eta[0:3], dtype=float)
    hold = float(mission.plan.hold_s)
    seg = Segment(
        "hold", f"Hold (AUTO.LOITER) at the reference's end {_fmt_p(p)}",
        np.array([0.0, hold]), np.stack([p, p]),
    )
    res = PhaseResult("hold", seg, check_segment(seg, space), check_fence(seg, space), seg)
    for h in _blocked(res.hits, space.margin):
        res.blocked = True
        res.findings.append(Finding(
            "error", "hold", f"the hold point {describe_hit(h, space.margin)}",
        ))
    return res


def landing_route(mission: Mission, start: np.ndarray) -> LandingRoute | None:
    """A clear landing from ``start`` (ENU m): at ``[plan] land_at`` if the mission names it,
    else straight down or at the nearest free spot (``gcs.plan.route.find_landing``); None if
    there is none (then the engine holds and says so). Also the abort landing."""
    return find_landing(start, airspace_of(mission), mission.plan.land_at)


def plan_landing(mission: Mission, space: Airspace, start: np.ndarray) -> PhaseResult:
    """The landing from the hold point ``start`` (module docstring)."""
    v = mission.vehicle
    land_at = mission.plan.land_at
    if land_at is None:
        nominal = _column(
            "landing", f"straight descent (AUTO.LAND) from {_fmt_p(start)} at "
            f"{v.land_speed:.2f} m/s", start[:2], float(start[2]), 0.0, float(v.land_speed),
        )
    else:
        wp = np.array([start, [land_at[0], land_at[1], start[2]], [land_at[0], land_at[1], 0.0]])
        nominal = _route_segment(
            "landing", f"straight transit to land_at ({land_at[0]:.2f}, {land_at[1]:.2f}) at "
            f"{start[2]:.2f} m, then straight descent", wp, mission, grounded=True,
        )
    res = PhaseResult(
        "landing", nominal, check_segment(nominal, space), check_fence(nominal, space), nominal
    )
    bad = _blocked(res.hits, space.margin)
    if not bad:
        return res
    res.blocked = True
    route = find_landing(start, space, land_at)
    if route is None:
        res.planned = None
        where = (
            f"at land_at ({land_at[0]:.2f}, {land_at[1]:.2f}) (the spot the mission names)"
            if land_at is not None else "and no free landing spot was found"
        )
        res.findings.append(Finding(
            "error", "landing",
            f"the {'way down' if land_at else 'descent'} {describe_hit(bad[0], space.margin)}; "
            f"no clear landing {where}",
        ))
        return res
    planned = _route_segment(
        "landing", f"planned landing at ({route.spot[0]:.2f}, {route.spot[1]:.2f}): "
        f"{_route_text(route.waypoints)}", route.waypoints, mission, grounded=True,
    )
    res.planned = planned
    res.planned_hits = check_segment(planned, space)
    res.rerouted = True
    res.findings.append(Finding(
        "warning", "landing",
        f"the descent {describe_hit(bad[0], space.margin)}; planned: land at "
        f"({route.spot[0]:.2f}, {route.spot[1]:.2f}) via {_route_text(route.waypoints)} "
        f"({planned.duration_s:.1f} s)",
    ))
    return res


def _resample(seg: Segment, dt: float) -> tuple[np.ndarray, np.ndarray]:
    if seg.t.size < 2 or seg.duration_s <= 0:
        return seg.t[:1], seg.p[:1]
    ts = np.arange(seg.t[0], seg.t[-1] + 1e-9, dt)
    ts = np.union1d(ts, seg.t[[0, -1]])
    ps = np.column_stack([np.interp(ts, seg.t, seg.p[:, i]) for i in range(3)])
    return ts, ps


def plan_abort(mission: Mission, space: Airspace, phases: list[PhaseResult]) -> PhaseResult:
    """Aborts: Hold, then land where the vehicle stands (or at land_at): the landing from
    points of the planned flight (the predicted one during tracking, where the reference was
    inside a margin) every :data:`ABORT_DT_S` s. A blocked descent is a note when
    a clear landing route exists from there, a warning where none does (the engine would hold
    there and say so)."""
    land_at = mission.plan.land_at
    samples: list[tuple[str, float, np.ndarray]] = []
    for ph in phases:
        # where the vehicle will be: the planned segment, or the predicted tracking flight
        seg = ph.predicted if ph.predicted is not None else ph.planned
        if seg is None or ph.phase == "landing":
            continue
        ts, ps = _resample(seg, ABORT_DT_S)
        for t, p in zip(ts, ps, strict=True):
            if p[2] > 1e-6:
                samples.append((ph.phase, float(t), p))
    how = (
        f"Hold, then land at land_at ({land_at[0]:.2f}, {land_at[1]:.2f})"
        if land_at is not None else "Hold, then land where it stands"
    )
    if not samples:
        seg = Segment("abort", how, np.array([0.0]), np.zeros((1, 3)), grounded=True)
        return PhaseResult("abort", seg, [], [], seg, note="no airborne points")
    # reference points inside the margin are not where the vehicle will be (the tracking
    # check reports them; the NMPC steers around): analyse the others
    inside = {i for i, (_, _, p) in enumerate(samples) if space.clearance(p) < space.margin}
    skipped = len(inside)
    samples = [s for i, s in enumerate(samples) if i not in inside]
    skip_note = (
        f" ({skipped} sampled points inside an obstacle's margin left out)" if skipped else ""
    )
    if not samples:
        seg = Segment("abort", how, np.array([0.0]), np.zeros((1, 3)), grounded=True)
        return PhaseResult("abort", seg, [], [], seg, note="no sampled point clear" + skip_note)
    pts = np.stack([p for _, _, p in samples])
    if land_at is None:
        xy = pts[:, :2]
    else:
        xy = np.tile(np.asarray(land_at, dtype=float), (pts.shape[0], 1))
    tops = np.column_stack([xy, pts[:, 2]])
    bottoms = np.column_stack([xy, np.zeros(pts.shape[0])])
    cl = space.edges_clearance(tops, bottoms)
    if land_at is not None:
        cl = np.minimum(cl, space.edges_clearance(pts, tops))
    blocked = np.flatnonzero(cl < space.margin)
    seg = Segment(
        "abort", how, np.array([s[1] for s in samples]), pts, grounded=True,
    )
    res = PhaseResult("abort", seg, [], [], seg)
    if blocked.size == 0:
        res.note = f"the landing is clear from all {len(samples)} sampled points" + skip_note
        return res
    res.blocked = True
    pick = blocked
    if pick.size > ABORT_MAX_SEARCHES:
        pick = blocked[np.linspace(0, blocked.size - 1, ABORT_MAX_SEARCHES).astype(int)]
    stranded = [i for i in pick if find_landing(pts[i], space, land_at) is None]
    runs: list[list[int]] = []
    for i in blocked:
        if runs and runs[-1][-1] == i - 1 and samples[i - 1][0] == samples[i][0]:
            runs[-1].append(int(i))
        else:
            runs.append([int(i)])
    where = ", ".join(
        f"{samples[r[0]][0]} t = {samples[r[0]][1]:.2f}..{samples[r[-1]][1]:.2f} s"
        for r in runs
    )
    res.note = (
        f"the straight landing is blocked from {blocked.size} of {len(samples)} sampled points "
        f"({where}); "
        + (
            ("a clear landing route was found from each" if pick.size == blocked.size
             else f"a clear landing route was found from each of {pick.size} searched")
            if not stranded
            else f"no clear landing route from {len(stranded)} of {pick.size} searched"
        )
        + skip_note
    )
    for i in stranded[:3]:
        ph, t, p = samples[i]
        res.findings.append(Finding(
            "warning", "abort",
            f"an abort during {ph} at t = {t:.2f} s {_fmt_p(p)} has no clear landing route: "
            "the station would hold there",
        ))
    if len(stranded) > 3:
        res.findings.append(Finding(
            "warning", "abort", f"... and {len(stranded) - 3} more such points",
        ))
    return res


def plan_flight(mission: Mission) -> list[PhaseResult]:
    """Every phase of the flight, checked, with clear alternatives where blocked (in order:
    takeoff, transit, tracking, hold, landing if ``[plan] land``, abort)."""
    space = airspace_of(mission)
    loop = ClosedLoop(mission)
    takeoff, start, complete = plan_takeoff(mission, space)
    phases = [takeoff]
    ref0 = mission.reference.sample(0.0)
    alt = float(mission.vehicle.takeoff_altitude)
    # the state tracking starts from: the take-off hover (the engine converges from there),
    # or at rest on the reference's start after a planned transit
    x0 = np.array([0.0, 0.0, alt, ref0.eta[3], 0.0, 0.0, 0.0, 0.0])
    if takeoff.planned is not None:
        transit = plan_transit(mission, space, start, complete, loop)
        phases.append(transit)
        if transit.rerouted:
            x0[0:3] = ref0.eta[0:3]
    phases.append(plan_tracking(mission, space, loop, x0))
    hold = plan_hold(mission, space)
    phases.append(hold)
    if mission.plan.land:
        phases.append(plan_landing(mission, space, hold.nominal.p[-1]))
    phases.append(plan_abort(mission, space, phases))
    by_name = {ph.phase: ph for ph in phases}
    for phase, text in check_fences(mission, phases):
        target = by_name.get(phase, phases[-1])
        target.findings.append(Finding("error", phase, text))
    for ph in phases:
        for fh in ph.fence:
            if fh.distance_m < 0:
                ph.findings.append(Finding(
                    "error", ph.phase,
                    f"leaves the geofence/altitude limit: {-fh.distance_m:.2f} m beyond "
                    f"{fh.face} at {_fmt_p(fh.point)}, t = {fh.t:.2f} s",
                ))
        near = [f for f in ph.fence if 0 <= f.distance_m < space.margin and f.face != "ground"]
        if near:
            fh = near[0]
            ph.findings.append(Finding(
                "warning", ph.phase,
                f"comes within {fh.distance_m:.2f} m of the geofence/altitude limit ({fh.face}) "
                f"at {_fmt_p(fh.point)}, t = {fh.t:.2f} s (margin {space.margin:.2f} m)",
            ))
    return phases
