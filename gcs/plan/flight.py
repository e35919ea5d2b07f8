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

import numpy as np

from controller.clearance import column_clear_height
from controller.lyapunov import auxiliary_law, saturate
from controller.model import rk4_step
from gcs.mission import Mission
from gcs.plan.abort import plan_abort
from gcs.plan.fence import check_fences
from gcs.plan.route import (
    MIN_LATERAL_ALT_M,
    Airspace,
    LandingRoute,
    clear_route,
    find_landing,
)
from gcs.plan.segments import (
    Finding,
    Hit,
    PhaseResult,
    Segment,
    _blocked,
    _column,
    _fmt_p,
    _route_segment,
    _route_text,
    airspace_of,
    check_fence,
    check_segment,
    describe_hit,
)

#: Sampling step (s) of the reference in the tracking segment.
TRACK_DT_S = 0.01
#: The predicted transit ends when the position error to the reference is below this (m).
TRANSIT_TOL_M = 0.1
#: Margin below the lowest obstacle reach when a blocked take-off column is left sideways (m).
TAKEOFF_EXIT_SLACK_M = 0.05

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
                # lazy: CasADi (controller.nmpc) only when a plan is made: the TUI's own process
                # loads the planner and plans nothing (its flight child does)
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
