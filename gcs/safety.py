"""Safety monitor: the last gate between the controller and the link.

Pure logic (no I/O): the flight engine (:mod:`gcs.engine`) feeds it each control step's
numbers and sends only what :meth:`SafetyMonitor.gate` lets through. Paper frame throughout
(ENU m, rad; inputs u = [u_x, u_y, u_z, u_psi] in m/s, m/s, m/s, rad/s). Times are vehicle
time (s). Thread-safe: the control thread gates, the link's receive thread and operator
threads record external events; one lock guards the counters and the event list.

Clock rule (vehicle time is authoritative): telemetry is stale when its *vehicle-time* age
exceeds ``telemetry_timeout_s``, or when the link is dead in wall time: nothing new for more
than :func:`link_dead_wall_s` (``max(telemetry_timeout_s, 1.0)`` s, NOT scaled by the speed
factor). A vehicle whose clock stops (a stalled SITL or mock freezes its world) is not stale
while it is stopped: its state is as old, in its own time, as when it stopped.

Rules, in order of evaluation:

1. Stale telemetry (the clock rule above): no setpoint leaves. The stream stops, so the
   vehicle's own offboard-loss failsafe takes over if it lasts.
2. Geofence box, maximum altitude, position tracking error: ``abort_action`` (hold or land).
   Heights (the box's floor and ceiling, ``max_altitude``) are measured from the ground: the
   height the vehicle's own estimate had at arming (:meth:`SafetyMonitor.record_ground`, 0
   until recorded; clipped to +-:data:`GROUND_REF_MAX_M`), because a real EKF's height on the
   ground sits off its origin (PX4 SIH: 0.1-0.5 m either way). The floor is not a breach while
   the vehicle reports itself on the ground or landing (EXTENDED_SYS_STATE ON_GROUND, LANDING):
   the estimate sinks below the ground at touchdown, and a landing is going to the floor by
   design (:func:`fence_out`). The horizontal box and the ceiling hold in every state.
   The tracking error counts beyond what the obstacles force (:func:`forced_deviation`):
   where the reference runs inside an obstacle's safety radius r_s, a vehicle that keeps out
   of r_s is at least that intrusion away from it, so the limit is ``max_tracking_error``
   plus it (the paper mission's reference runs through its obstacle's centre).
   ``[[fences]]`` (inclusion/exclusion polygons and circles, ``controller.fences``): **hold**
   before one is crossed: when the vehicle, or the point where it would come to rest
   (its horizontal velocity times ``stop_time_s`` ahead), is less than ``fence_margin_m``
   from a boundary on the allowed side (or beyond it) (:func:`fence_events`).
3. Non-finite controller output: the certified fallback (saturated h(x)) is sent if it is
   finite, else nothing and ``abort_action``.
4. Any |u_i| > u_max_i: clipped to the bound (counted as a u_max violation of the controller).
5. The controller's own fallback (solver failure, missed deadline) is flagged and counted.
6. Operator abort: hold at once, then land.

Every event is returned as a :class:`SafetyEvent` and counted in :attr:`SafetyMonitor.counts`.
"""

from __future__ import annotations

import threading
from collections import Counter
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from controller.fences import Fence
from controller.frames import body_to_world_enu
from gcs.events import SafetyKind, Severity
from gcs.mission import AbortAction
from gcs.safety_heights import (  # noqa: F401  (re-exported: the rules' home is gcs.safety)
    FLOOR_EXEMPT_LANDED_STATES,
    GROUND_REF_MAX_M,
    fence_out,
    forced_deviation,
    ground_reference,
)

if TYPE_CHECKING:
    from gcs.mission import SafetyLimits



class GateAction(StrEnum):
    """What the gate asks of the runner now."""

    CONTINUE = "continue"
    HOLD = "hold"
    LAND = "land"


class EventAction(StrEnum):
    """What was done about a safety event (events.jsonl's and control.csv's ``action``)."""

    NONE = "none"
    #: no setpoint sent (stale telemetry)
    BLOCK = "block"
    #: the output clipped to u_max
    CLIP = "clip"
    #: the certified fallback sent
    FALLBACK = "fallback"
    HOLD = "hold"
    LAND = "land"
#: u_max tolerance: an output counts as violating only beyond this relative excess.
U_MAX_RTOL = 1e-9
#: Floor (wall s, unscaled) of the dead-link bound: a machine-wide stall shorter than this
#: never counts as a lost link, whatever the vehicle's speed factor.
LINK_DEAD_FLOOR_S = 1.0


def link_dead_wall_s(telemetry_timeout_s: float) -> float:
    """Wall seconds (unscaled) without new telemetry after which the link counts as dead."""
    return max(float(telemetry_timeout_s), LINK_DEAD_FLOOR_S)


def is_stale(age_vehicle_s: float, age_wall_s: float, telemetry_timeout_s: float) -> bool:
    """The stale rule: vehicle-time age above ``telemetry_timeout_s``, or wall age (unscaled)
    above :func:`link_dead_wall_s`. NaN/inf ages are stale."""
    return (not age_vehicle_s <= telemetry_timeout_s) or (
        not age_wall_s <= link_dead_wall_s(telemetry_timeout_s)
    )


@dataclass(frozen=True)
class SafetyEvent:
    """One safety event: ``kind`` (stable identifier), ``severity``, a human ``message``, the
    vehicle time ``t`` (s, None if unknown), the action taken. A kind or severity given as
    its string is turned into the member (an unknown one is a ValueError)."""

    kind: SafetyKind
    severity: Severity
    message: str
    t: float | None = None
    action: EventAction = EventAction.NONE
    data: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", SafetyKind(self.kind))
        object.__setattr__(self, "severity", Severity(self.severity))
        object.__setattr__(self, "action", EventAction(self.action))

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "severity": self.severity,
            "message": self.message,
            "t": self.t,
            "action": self.action,
            **({"data": self.data} if self.data else {}),
        }


@dataclass(frozen=True)
class GateDecision:
    """What may leave: ``u`` (4,) to send, or None (nothing is sent this period); ``action``
    the runner must take now; ``fallback`` True when u is the certified fallback."""

    u: np.ndarray | None
    action: GateAction
    events: tuple[SafetyEvent, ...]
    fallback: bool = False
    clipped: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "action", GateAction(self.action))

    @property
    def send(self) -> bool:
        return self.u is not None


@dataclass(frozen=True)
class Limits:
    """The limits the monitor enforces (ENU m, s); built from the mission's SafetyLimits."""

    u_max: np.ndarray
    geofence_min: np.ndarray
    geofence_max: np.ndarray
    max_altitude: float
    max_tracking_error: float
    telemetry_timeout_s: float
    abort_action: AbortAction = AbortAction.LAND
    fences: tuple[Fence, ...] = ()
    fence_margin_m: float = 0.5
    stop_time_s: float = 0.0
    obstacles: tuple[Any, ...] = ()

    @classmethod
    def from_mission(cls, safety: SafetyLimits, u_max: np.ndarray,
                     obstacles: tuple[Any, ...] | list[Any] = ()) -> Limits:
        """From ``Mission.safety`` (SafetyLimits), the vehicle's u_max (4,) and the mission's
        obstacles (for :func:`forced_deviation`)."""
        try:
            action = AbortAction(safety.abort_action)
        except ValueError:
            raise ValueError(
                f"abort_action must be 'hold' or 'land', got {safety.abort_action!r}"
            ) from None
        return cls(
            u_max=np.asarray(u_max, dtype=float),
            geofence_min=np.asarray(safety.geofence_min, dtype=float),
            geofence_max=np.asarray(safety.geofence_max, dtype=float),
            max_altitude=float(safety.max_altitude),
            max_tracking_error=float(safety.max_tracking_error),
            telemetry_timeout_s=float(safety.telemetry_timeout_s),
            abort_action=action,
            fences=tuple(getattr(safety, "fences", ())),
            fence_margin_m=float(getattr(safety, "fence_margin_m", 0.5)),
            stop_time_s=float(getattr(safety, "stop_time_s", 0.0)),
            obstacles=tuple(obstacles),
        )


def stop_point(x: np.ndarray, stop_time_s: float) -> np.ndarray:
    """Where the vehicle in state ``x`` (8,) comes to rest horizontally (ENU m, (2,)): its
    position plus its world horizontal velocity times ``stop_time_s``."""
    x = np.asarray(x, dtype=float)
    v = body_to_world_enu(x[4:7], float(x[3]))
    return x[0:2] + v[0:2] * float(stop_time_s)


def fence_margins(x: np.ndarray, limits: Limits) -> list[tuple[Fence, float]]:
    """Per fence, the smaller margin (m, positive on the allowed side) of the vehicle's
    position and of its stop point (:func:`stop_point`) and of the straight way between."""
    p = np.asarray(x, dtype=float)[0:2]
    q = stop_point(x, limits.stop_time_s)
    return [(f, f.segment_margin(p, q, step_m=0.1)[0]) for f in limits.fences]


def within_u_max(u: np.ndarray, u_max: np.ndarray) -> bool:
    """True when every |u_i| <= u_max_i (with a 1e-9 relative tolerance) and u is finite."""
    u = np.asarray(u, dtype=float)
    return bool(np.all(np.isfinite(u)) and np.all(np.abs(u) <= u_max * (1.0 + U_MAX_RTOL)))


class SafetyMonitor:
    """Stateful gate; one instance per flight. Thread-safe (one re-entrant lock): read the
    counters through :meth:`counts_copy` / :meth:`events_copy` from other threads.

    ``time_scale`` (the vehicle's speed factor) is kept for callers' information only: the
    stale rule does not scale wall time (see the module docstring)."""

    def __init__(self, limits: Limits, time_scale: float = 1.0) -> None:
        self.limits = limits
        self.time_scale = max(float(time_scale), 1e-3)
        self._lock = threading.RLock()
        self.counts: Counter[str] = Counter()
        self.events: list[SafetyEvent] = []
        self.u_max_violations = 0
        self.fallbacks = 0
        self.missed_deadlines = 0
        self.stale_steps = 0
        self.tripped: SafetyEvent | None = None  # first limit event that asked for hold/land
        self.ground_z = 0.0  # ENU m: the estimate's height at arming (record_ground)

    # -------------------------------------------------------------- helpers
    def _event(
        self,
        kind: SafetyKind | str,
        severity: Severity | str,
        message: str,
        t: float | None,
        action: EventAction | str = EventAction.NONE,
        **data: Any,
    ) -> SafetyEvent:
        ev = SafetyEvent(kind, severity, message, t, action, data)
        with self._lock:
            self.counts[ev.kind] += 1
            self.events.append(ev)
        return ev

    def _trip(self, ev: SafetyEvent) -> None:
        with self._lock:
            if self.tripped is None:
                self.tripped = ev

    def record_ground(self, z_enu: float) -> float:
        """Record the estimate's height (ENU m) at arming as the ground the heights are
        measured from (:func:`ground_reference`); returns the reference kept."""
        with self._lock:
            self.ground_z = ground_reference(z_enu)
            return self.ground_z

    def counts_copy(self) -> dict[str, int]:
        """A consistent copy of the event counts."""
        with self._lock:
            return dict(self.counts)

    def events_copy(self) -> list[SafetyEvent]:
        """A consistent copy of the events so far."""
        with self._lock:
            return list(self.events)

    def record_external(
        self,
        kind: SafetyKind | str,
        severity: Severity | str,
        message: str,
        t: float | None = None,
        action: EventAction | str = EventAction.NONE,
        **data: Any,
    ) -> SafetyEvent:
        """Log and count an event found outside the gate (link loss, operator abort, ...)."""
        return self._event(kind, severity, message, t, action, **data)

    def is_stale(self, age_vehicle_s: float, age_wall_s: float) -> bool:
        """Stale: vehicle-time age above ``telemetry_timeout_s``, or wall age (unscaled) above
        :func:`link_dead_wall_s` (the link is dead). NaN/inf ages are stale."""
        return is_stale(age_vehicle_s, age_wall_s, self.limits.telemetry_timeout_s)

    def check_limits(
        self, x: np.ndarray, ref_eta: np.ndarray | None, t: float | None,
        landed_state: int | None = None,
    ) -> list[SafetyEvent]:
        """Geofence, altitude and tracking-error checks at state ``x`` (8,) against the
        reference position ``ref_eta`` (4,) or None (no tracking check); heights from
        :attr:`ground_z`, the floor per ``landed_state`` (MAV_LANDED_STATE, :func:`fence_out`)."""
        lim = self.limits
        p = np.asarray(x, dtype=float)[0:3]
        out: list[SafetyEvent] = []
        act = lim.abort_action
        if not np.all(np.isfinite(p)):
            out.append(
                self._event("bad_state", "critical", "non-finite position in telemetry", t, act)
            )
            return out
        gz = self.ground_z
        if fence_out(p, lim.geofence_min, lim.geofence_max, gz, landed_state):
            out.append(
                self._event(
                    "geofence",
                    "critical",
                    f"position {np.round(p, 2).tolist()} m outside geofence "
                    f"{lim.geofence_min.tolist()}..{lim.geofence_max.tolist()} (heights from "
                    f"the ground at arming, z = {gz:.2f} m): {act}",
                    t,
                    act,
                    position=p.tolist(),
                )
            )
        for fence, m in fence_margins(x, lim):
            if m < lim.fence_margin_m:
                where = "beyond" if m < 0 else "within"
                out.append(
                    self._event(
                        "fence",
                        "critical",
                        f"position {np.round(p, 2).tolist()} m: stopping would end "
                        f"{abs(m):.2f} m {where} the boundary of {fence.describe()} (keep "
                        f"{lim.fence_margin_m:g} m): hold",
                        t,
                        "hold",
                        fence=fence.name,
                        margin_m=m,
                    )
                )
                break
        if p[2] - gz > lim.max_altitude:
            out.append(
                self._event(
                    "altitude",
                    "critical",
                    f"altitude {p[2] - gz:.2f} m above max_altitude {lim.max_altitude} m: {act}",
                    t,
                    act,
                )
            )
        if ref_eta is not None:
            ref_p = np.asarray(ref_eta, dtype=float)[0:3]
            err = float(np.linalg.norm(ref_p - p))
            forced = forced_deviation(ref_p, lim.obstacles)
            if not err <= lim.max_tracking_error + forced:
                extra = f" + {forced:.2f} m the obstacles force" if forced > 0 else ""
                out.append(
                    self._event(
                        "tracking_error",
                        "critical",
                        f"tracking error {err:.2f} m exceeds max_tracking_error "
                        f"{lim.max_tracking_error} m{extra}: {act}",
                        t,
                        act,
                        error_m=err,
                    )
                )
        return out

    # -------------------------------------------------------------- the gate
    def gate(
        self,
        u: np.ndarray,
        *,
        x: np.ndarray,
        ref_eta: np.ndarray | None,
        t: float | None,
        age_vehicle_s: float,
        age_wall_s: float,
        h_saturated: np.ndarray | None = None,
        controller_fallback: bool = False,
        fallback_reason: str = "",
        deadline_missed: bool = False,
        landed_state: int | None = None,
    ) -> GateDecision:
        """Decide what leaves for one control step.

        ``u`` is the controller's output (4,); ``h_saturated`` the certified fallback at the
        same state; ``controller_fallback``/``fallback_reason`` the StepRecord's flag;
        ``deadline_missed`` True when the step finished after its period (the engine then
        passes the fallback as ``u`` and sets this); ``landed_state`` the vehicle's
        MAV_LANDED_STATE (None: unknown) for the geofence floor (:func:`fence_out`).
        """
        with self._lock:
            return self._gate(
                u,
                x=x,
                ref_eta=ref_eta,
                t=t,
                age_vehicle_s=age_vehicle_s,
                age_wall_s=age_wall_s,
                h_saturated=h_saturated,
                controller_fallback=controller_fallback,
                fallback_reason=fallback_reason,
                deadline_missed=deadline_missed,
                landed_state=landed_state,
            )

    def _gate(
        self,
        u: np.ndarray,
        *,
        x: np.ndarray,
        ref_eta: np.ndarray | None,
        t: float | None,
        age_vehicle_s: float,
        age_wall_s: float,
        h_saturated: np.ndarray | None,
        controller_fallback: bool,
        fallback_reason: str,
        deadline_missed: bool,
        landed_state: int | None = None,
    ) -> GateDecision:
        """The gate in its phases: stale telemetry blocks; the limits pick the action; a
        non-finite output becomes h(x) (or nothing and the abort action); u_max clips; a
        fallback is counted and noted."""
        events: list[SafetyEvent] = []
        if self.is_stale(age_vehicle_s, age_wall_s):
            events.append(self._stale(age_vehicle_s, age_wall_s, t))
            return GateDecision(None, GateAction.CONTINUE, tuple(events))
        action = self._limits_action(x, ref_eta, t, landed_state, events)
        u_arr = np.asarray(u, dtype=float).reshape(-1)
        fallback = bool(controller_fallback or deadline_missed)
        if u_arr.shape != (4,) or not np.all(np.isfinite(u_arr)):
            h = self._finite_fallback(h_saturated, t, events)
            if h is None:
                return GateDecision(None, self.limits.abort_action, tuple(events), fallback=True)
            u_arr, fallback = h, True
        u_arr, clipped = self._clip(u_arr, t, events)
        if fallback:
            self._note_fallback(deadline_missed, fallback_reason, t, events)
        return GateDecision(u_arr, action, tuple(events), fallback=fallback, clipped=clipped)

    def _stale(self, age_vehicle_s: float, age_wall_s: float, t: float | None) -> SafetyEvent:
        """Counted and said: telemetry too old, no setpoint sent."""
        lim = self.limits
        self.stale_steps += 1
        return self._event(
            "stale_telemetry",
            "warning",
            f"telemetry {age_vehicle_s:.2f} s old in vehicle time, {age_wall_s:.2f} s "
            f"in wall time (limits {lim.telemetry_timeout_s} s vehicle, "
            f"{link_dead_wall_s(lim.telemetry_timeout_s):.2f} s wall): "
            "no setpoint sent",
            t,
            "block",
            age_vehicle_s=age_vehicle_s,
            age_wall_s=age_wall_s,
        )

    def _limits_action(self, x: np.ndarray, ref_eta: np.ndarray | None, t: float | None,
                       landed_state: int | None, events: list[SafetyEvent]) -> GateAction:
        """The mission's limits checked (their events appended): a fence ahead holds, any
        other limit takes the mission's abort action (and trips); none: continue."""
        limit_events = self.check_limits(x, ref_eta, t, landed_state)
        events.extend(limit_events)
        if not limit_events:
            return GateAction.CONTINUE
        self._trip(limit_events[0])
        only_fence = all(e.kind == SafetyKind.FENCE for e in limit_events)
        return GateAction.HOLD if only_fence else GateAction(self.limits.abort_action)

    def _finite_fallback(self, h_saturated: np.ndarray | None, t: float | None,
                         events: list[SafetyEvent]) -> np.ndarray | None:
        """For a non-finite controller output: the certified h(x) if it is finite, else
        None (nothing is sent; the abort action, tripped). Said in ``events``."""
        lim = self.limits
        h = None if h_saturated is None else np.asarray(h_saturated, dtype=float).reshape(-1)
        if h is not None and h.shape == (4,) and np.all(np.isfinite(h)):
            events.append(
                self._event(
                    "nonfinite_u",
                    "critical",
                    "controller output not finite: certified fallback h(x) sent",
                    t,
                    "fallback",
                )
            )
            return h
        events.append(
            self._event(
                "nonfinite_u",
                "critical",
                "controller output and fallback not finite: nothing sent; "
                f"{lim.abort_action}",
                t,
                lim.abort_action,
            )
        )
        self._trip(events[-1])
        return None

    def _clip(self, u_arr: np.ndarray, t: float | None,
              events: list[SafetyEvent]) -> tuple[np.ndarray, bool]:
        """``u_arr`` within u_max (counted and said when it was not): (u, clipped)."""
        lim = self.limits
        if within_u_max(u_arr, lim.u_max):
            return u_arr, False
        self.u_max_violations += 1
        excess = float(np.max(np.abs(u_arr) - lim.u_max))
        events.append(
            self._event(
                "u_max_violation",
                "warning",
                f"controller output {np.round(u_arr, 4).tolist()} exceeds u_max by "
                f"{excess:.3g}: "
                "clipped",
                t,
                "clip",
                excess=excess,
            )
        )
        return np.clip(u_arr, -lim.u_max, lim.u_max), True

    def _note_fallback(self, deadline_missed: bool, fallback_reason: str, t: float | None,
                       events: list[SafetyEvent]) -> None:
        """A step on the certified h(x): counted (a missed deadline too) and noted."""
        self.fallbacks += 1
        if deadline_missed:
            self.missed_deadlines += 1
        reason = "missed deadline" if deadline_missed else (fallback_reason or "solver fallback")
        events.append(
            self._event(
                "fallback",
                "info",
                f"certified fallback h(x) used: {reason}",
                t,
                "fallback",
                reason=reason,
            )
        )
