"""Which path is flown: planned routes (take-off exit, transit, landing) with the mission's
NMPC and obstacle cost, and the clear landing every landing and abort goes through.

A route (waypoints, ENU m, from ``gcs.plan``) is flown as a :class:`RouteReference`: one
``controller.trajectories.Line`` per leg (rest to rest, so the vehicle follows the straight leg
the plan verified, turning at each corner at rest), yaw held at the heading it had when the
route began. The station streams it like the mission's reference: the same NMPC (obstacles in
its cost), the same safety gate, one setpoint per control period (:class:`gcs.engine.tracking
.Tracker`); the vehicle then settles at the last waypoint for :data:`SETTLE_S` s and holds.

Landing (:meth:`PathFlier.land_clear`): from where the vehicle is, ``gcs.plan.landing_route``
(at ``[plan] land_at`` if named, else straight down if clear, else the nearest free spot). A
straight way down is the autopilot's land mode (PX4 AUTO.LAND, ArduPilot LAND); otherwise the
route to the top of the free column is flown with the NMPC, then the land mode straight down
that column. If there is no clear landing the
vehicle holds and the station says so (event ``no_clear_landing``, summary key
``no_clear_landing``) and raises :class:`SessionError`: it never descends into an obstacle.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from controller.reference import RefBatch, Reference
from controller.simulate import Controller
from controller.trajectories import Line, Trajectory, YawFixed
from gcs.engine.procedures import Procedures
from gcs.engine.state import landed_disarmed
from gcs.engine.tracking import Tracker
from gcs.engine.types import SessionError
from gcs.plan import landing_route
from gcs.plan.feasibility import speed_limits
from gcs.plan.segments import ROUTE_SPEED_M_S

#: Extra reference time (s) after a route's last leg, holding its last waypoint.
SETTLE_S = 2.0
#: Waypoints closer than this (m) to the previous one are dropped.
MIN_LEG_M = 0.02

PhaseFn = Callable[[], str | None]


class RouteReference(Reference):
    """Straight legs through ``waypoints`` ((k, 3) ENU m, k >= 2), each a rest-to-rest
    ``Line`` whose peak horizontal speed is at most ``speed_h`` and peak vertical speed at most
    ``speed_v`` (m/s); yaw fixed at ``yaw`` (rad). Holds the first point before t = 0 and the
    last after :attr:`duration` (s)."""

    def __init__(
        self, waypoints: np.ndarray, yaw: float, speed_h: float, speed_v: float
    ) -> None:
        wp = np.asarray(waypoints, dtype=float)
        if wp.ndim != 2 or wp.shape[0] < 2 or wp.shape[1] != 3:
            raise ValueError(f"route: need >= 2 waypoints (k, 3), got shape {wp.shape}")
        self.waypoints = wp
        self.yaw_rad = float(yaw)
        yaw_mode = YawFixed(self.yaw_rad)
        self.legs: list[Trajectory] = []
        starts = [0.0]
        for a, b in zip(wp[:-1], wp[1:], strict=True):
            d = b - a
            h, v = float(np.hypot(d[0], d[1])), abs(float(d[2]))
            # Line's peak speed is 35/16 of its mean: the leg time that keeps both peaks
            mean_t = max(h / speed_h, v / speed_v, 1e-3)
            line = Line(a, b, duration=35.0 / 16.0 * mean_t)
            self.legs.append(Trajectory(line, yaw_mode))
            starts.append(starts[-1] + float(line.duration or 0.0))
        self.starts = np.asarray(starts)
        self.duration = float(self.starts[-1])

    def sample_many(self, ts: np.ndarray) -> RefBatch:
        ts = np.atleast_1d(np.asarray(ts, dtype=float))
        idx = np.clip(np.searchsorted(self.starts, ts, side="right") - 1, 0, len(self.legs) - 1)
        eta = np.zeros((ts.size, 4))
        eta_dot = np.zeros((ts.size, 4))
        eta_ddot = np.zeros((ts.size, 4))
        for i in np.unique(idx):
            sel = idx == i
            b = self.legs[int(i)].sample_many(ts[sel] - self.starts[int(i)])
            eta[sel], eta_dot[sel], eta_ddot[sel] = b.eta, b.eta_dot, b.eta_ddot
        return RefBatch(ts, eta, eta_dot, eta_ddot)


def route_speeds(proc: Procedures) -> tuple[float, float]:
    """(horizontal, vertical) route speed (m/s): the plan's, within the vehicle's limits."""
    lim = speed_limits(proc.model)
    v = proc.mission.vehicle
    return (
        float(min(ROUTE_SPEED_M_S, lim[0], lim[1])),
        float(min(v.takeoff_speed, v.land_speed, lim[2])),
    )


class PathFlier:
    """Flies routes and clear landings on the session's control thread.

    ``controller_of()`` gives the session's NMPC (built in preflight); ``phase_of()`` the
    flight phase the timeline is in (``abort`` makes a landing the abort's);
    ``pin(phase | None)`` holds the measured phase while a route is flown."""

    def __init__(
        self,
        proc: Procedures,
        controller_of: Callable[[], Controller],
        phase_of: PhaseFn,
        pin: Callable[[str | None], None],
    ) -> None:
        self.proc = proc
        self._controller_of = controller_of
        self._phase_of = phase_of
        self._pin = pin
        #: set when a landing was refused for want of a clear way down (summary key)
        self.no_clear_landing = ""
        #: the phase of the route being flown now (None: none)
        self.flying_route: str | None = None

    def fly_route(self, waypoints: np.ndarray, phase: str, what: str) -> None:
        """Fly ``waypoints`` (ENU m; the first is replaced by where the vehicle is) with the
        NMPC in OFFBOARD, settle at the last one, then Hold. ``phase``: the flight phase it
        is measured in and control.csv's ``phase``."""
        proc = self.proc
        link = proc.link()
        x = link.telemetry().state_enu()
        wp = [x[0:3].copy()]
        for p in np.asarray(waypoints, dtype=float)[1:]:
            if np.linalg.norm(p - wp[-1]) >= MIN_LEG_M:
                wp.append(p.copy())
        if len(wp) < 2:
            return
        sh, sv = route_speeds(proc)
        ref = RouteReference(np.stack(wp), float(x[3]), sh, sv)
        text = " -> ".join(f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})" for p in wp)
        self._pin(phase)
        self.flying_route = phase
        try:
            proc.emit(
                "route",
                f"{what}: flying {text} with the NMPC ({ref.duration:.1f} s)",
                phase=phase,
                waypoints=[p.tolist() for p in wp],
            )
            hold = x[0:4].copy()
            proc.enter_offboard(lambda _x: hold)
            ctrl = self._controller_of()
            if hasattr(ctrl, "reset"):
                ctrl.reset()
            st = link.telemetry()
            with proc.state.lock:
                saved = proc.state.t_offset_s
                proc.state.t_offset_s = (st.lpn_time_ms or 0) / 1000.0
            try:
                Tracker(proc, ctrl).track(
                    ref.duration + SETTLE_S, ref=ref, step_phase=phase, progress=False
                )
            finally:
                with proc.state.lock:
                    proc.state.t_offset_s = saved
                if hasattr(ctrl, "reset"):
                    ctrl.reset()
            proc.hold_mode()
            proc.emit("route_done", f"{what}: done; holding", phase=phase)
        finally:
            self.flying_route = None
            self._pin(None)

    def land_clear(self, fly: bool = True) -> None:
        """Land without descending into an obstacle (module docstring). ``fly`` False (no
        usable telemetry to steer by): only a straight way down is taken, else Hold."""
        proc = self.proc
        link = proc.link()
        st = link.telemetry()
        if landed_disarmed(st) or not st.has_state():
            proc.land()
            return
        p = st.state_enu()[0:3]
        route = landing_route(proc.mission, p)
        where = f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})"
        straight = route is not None and not route.moved and route.waypoints.shape[0] == 2
        if route is None or (not fly and not straight):
            why = "no clear landing route" if route is None else "the way down is blocked"
            msg = (
                f"{why} from {where}: holding there (the straight descent would enter an "
                "obstacle); land it by hand or move it clear"
            )
            self.no_clear_landing = msg
            try:
                proc.hold()
            except SessionError as exc:
                msg += f"; Hold not confirmed ({exc})"
            proc.emit("no_clear_landing", msg, "critical", position=p.tolist())
            raise SessionError(msg)
        if not straight:
            phase = "abort" if self._phase_of() == "abort" else "landing"
            spot = f"({route.spot[0]:.2f}, {route.spot[1]:.2f})"
            self.proc.emit(
                "landing_route",
                f"the way down from {where} is not straight: landing at {spot}",
                phase=phase,
            )
            self.fly_route(route.waypoints[:-1], phase, f"route to the landing spot {spot}")
        proc.land()
