"""The identification flight (``gcs identify --fly``): a bounded excitation around a hover point.

After the take-off (the mission's ``takeoff_altitude``, its reference's first heading) the
vehicle holds that point; :class:`ExcitationFlight` enters OFFBOARD holding it, then streams one
setpoint per control period (vehicle time) of the schedule of
:func:`gcs.identify.excitation.build_excitation`: one axis at a time, the excited axis gets the
excitation command open loop, every other axis (and every axis during the schedule's holds) the
position-hold law :meth:`gcs.engine.procedures.Procedures.station_keep_u` towards the hover
point. Every setpoint passes the safety gate (u_max, geofence, altitude, tracking error
measured against the hover point, stale telemetry) and is logged in control.csv (phase
``excite``, status ``excite:<piece>``); the tlog records it like any flight. At the end: Hold.

Bounds, checked before anything is flown (:func:`plan_excitation`): the excitation's commanded
excursion (:meth:`Excitation.peak_displacement`) times :data:`EXCURSION_FACTOR` (the vehicle's
gain is unknown: the model's could be off by that much, and a loop can overshoot) must keep the
hover point's neighbourhood inside the geofence, below the altitude limit, above
:data:`MIN_HOLD_HEIGHT_M` and within the mission's tracking-error limit; otherwise the
amplitude is lowered until it does, and if that takes it below :data:`MIN_AMPLITUDE` of u_max
(too little to identify from) the flight is refused (:class:`ExcitationError`). The
low-frequency ``orbit`` pieces (a lap of constant body speed and yaw rate on x and y, for the
steady-state gain) are sized on their own: their speed is lowered until the planned orbit
(diameter 2 A_o / r, times the factor) fits the same horizontal room; if that takes it below
:data:`MIN_AMPLITUDE` of u_max they are left out (said in the ``excitation`` event) and the
fit's gain is the fast pieces' one. During an orbit the orbit's axis and yaw are open loop,
the other horizontal axis gets 0 (it is the lateral/forward one of a circle flown at constant
body speed: 0 in calm air) and z the position-hold law.

A piece whose vehicle drifts anyway (an open-loop orbit in a breeze, a vehicle whose loop
creeps) is **cut**, not flown into the limit: once the vehicle is :data:`CUT_FRACTION` of
``max_tracking_error`` from the hover point during a piece, the rest of that piece is station
keeping (status ``excite:cut:<piece>``, one ``excitation_cut`` event, summary
``excitation.cut``), and the schedule goes on with the next piece. The fit takes what was flown.

Paper frame: ENU world, FLU body, yaw CCW; commands [forward, left, up m/s, yaw rate rad/s].
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.engine.clock import telemetry_lost
from gcs.engine.headless import Start, can_command, fail_flight, finish_flight, start_flight
from gcs.engine.procedures import Procedures
from gcs.engine.session import FlightSession, LinkFactory
from gcs.engine.types import (
    Interrupt,
    Interrupted,
    Outcome,
    Phase,
    Result,
    RunResult,
    SessionError,
    SessionEvent,
)
from gcs.identify.excitation import (
    AXES,
    ORBIT_AXES,
    PIECES,
    Excitation,
    PieceKind,
    build_excitation,
)
from gcs.link import LockstepMismatch
from gcs.mission import Mission
from gcs.record import StepRow
from gcs.safety import GateAction

#: The planned excursion is the commanded one times this (unknown gain, overshoot).
EXCURSION_FACTOR = 2.0
#: The hover point minus the vertical excursion must stay this high above home (m).
MIN_HOLD_HEIGHT_M = 0.5
#: Lowest amplitude (fraction of u_max) worth flying: below it the fit would refuse the axis.
MIN_AMPLITUDE = 0.15
#: Default amplitude (fraction of u_max).
DEFAULT_AMPLITUDE = 0.5
#: A piece is cut (station keeping for its rest) once the vehicle is this fraction of the
#: mission's max_tracking_error from the hover point.
CUT_FRACTION = 0.7


class ExcitationError(ValueError):
    """The excitation cannot be flown within the mission's limits (message says why)."""


@dataclass(frozen=True)
class ExcitationPlan:
    """An excitation that fits the mission around ``hover`` [x, y, z, psi] (ENU m, rad):
    ``amplitude`` (fraction of u_max), the planned excursion (m, m, m, rad) per axis (world
    x, y along the hover heading, z, heading) and ``orbit_amplitude`` (fraction of u_max; 0:
    no room for the orbits, left out)."""

    excitation: Excitation
    hover: np.ndarray
    amplitude: float
    excursion: np.ndarray
    orbit_amplitude: float = 0.0


def plan_excitation(
    mission: Mission,
    hover: Sequence[float],
    axes: Sequence[str] = AXES,
    amplitude: float = DEFAULT_AMPLITUDE,
    step_s: float = 1.0,
    chirp_s: float = 6.0,
    hold_s: float = 2.0,
    orbit_s: float = 20.0,
    pieces: Sequence[str] = PIECES,
) -> ExcitationPlan:
    """The excitation for ``axes`` around ``hover``, its amplitude lowered (if needed) until
    the planned excursion fits the mission's limits (module docstring); ExcitationError if it
    cannot at :data:`MIN_AMPLITUDE` or more. ``orbit_s``: the orbit's lap time (s);
    ``pieces``: which pieces (default all, orbit included)."""
    hv = np.asarray(hover, dtype=float).reshape(4)
    um = np.asarray(mission.vehicle.model.u_max, dtype=float)
    s = mission.safety
    fast = [p for p in pieces if p != PieceKind.ORBIT]
    want_orbit = PieceKind.ORBIT in pieces and any(a in ORBIT_AXES for a in axes)
    try:
        # the orbit alone is a valid excitation only for its speed: check its arguments here
        build_excitation(um, axes, amplitude, pieces=pieces, step_s=step_s, chirp_s=chirp_s,
                         hold_s=hold_s, orbit_s=orbit_s)
        unit = build_excitation(um, axes, amplitude, pieces=fast, step_s=step_s,
                                chirp_s=chirp_s, hold_s=hold_s) if fast else None
    except ValueError as exc:
        raise ExcitationError(f"excitation: {exc}") from None
    if unit is None:
        raise ExcitationError("excitation: the orbit alone does not identify tau and delay: "
                              "add doublet, steps or chirp")
    peak = unit.peak_displacement() * EXCURSION_FACTOR  # at ``amplitude``
    # room around the hover point, per axis (horizontal: either body axis may point anywhere)
    lo, hi = np.asarray(s.geofence_min, float), np.asarray(s.geofence_max, float)
    room_h = min(hv[0] - lo[0], hi[0] - hv[0], hv[1] - lo[1], hi[1] - hv[1])
    room_up = min(hi[2], s.max_altitude) - hv[2]
    room_down = hv[2] - max(lo[2], MIN_HOLD_HEIGHT_M)
    limits = {
        "horizontal (geofence)": (max(peak[0], peak[1]), room_h),
        "up (geofence/altitude)": (peak[2], room_up),
        "down (geofence/min height)": (peak[2], room_down),
        "tracking-error limit": (float(np.max(peak[0:3])), s.max_tracking_error * 0.8),
    }
    scale = 1.0
    for name, (need, room) in limits.items():
        if need <= 0:
            continue
        if room <= 0:
            raise ExcitationError(
                f"excitation: the hover point {np.round(hv[:3], 2).tolist()} has no room "
                f"{name}: it is at or beyond the limit")
        scale = min(scale, room / need)
    amp = amplitude * scale
    if amp < MIN_AMPLITUDE:
        raise ExcitationError(
            f"excitation: only {amp:.2f} x u_max fits around the hover point "
            f"{np.round(hv[:3], 2).tolist()} (needs >= {MIN_AMPLITUDE}): widen the geofence, "
            "raise the tracking-error limit or the take-off altitude")
    # the orbit: diameter 2 A_o / r (times the factor) within the horizontal room and the
    # tracking-error limit, whichever body axis it is flown on
    orbit_amp = 0.0
    if want_orbit:
        rate = 2 * math.pi / orbit_s
        room = min(room_h, s.max_tracking_error * 0.8)
        u_h = max(float(um[AXES.index(a)]) for a in axes if a in ORBIT_AXES)
        orbit_amp = min(amplitude, room * rate / (2.0 * EXCURSION_FACTOR * u_h))
        if orbit_amp < MIN_AMPLITUDE:
            orbit_amp = 0.0
    final = list(pieces) if orbit_amp > 0 else fast
    exc = build_excitation(um, axes, amp, pieces=final, step_s=step_s, chirp_s=chirp_s,
                           hold_s=hold_s, orbit_s=orbit_s, orbit_amplitude=orbit_amp or None)
    excursion = exc.peak_displacement() * EXCURSION_FACTOR
    if orbit_amp > 0:  # any heading: the orbit's distance bounds both horizontal axes
        excursion[0:2] = np.maximum(excursion[0:2], exc.peak_distance() * EXCURSION_FACTOR)
    return ExcitationPlan(exc, hv, float(amp), excursion, float(orbit_amp))


class ExcitationFlight:
    """Flies one :class:`ExcitationPlan` on a session's procedures (module docstring)."""

    def __init__(self, plan_fn: Callable[[np.ndarray], ExcitationPlan]) -> None:
        self._plan_fn = plan_fn
        self.plan: ExcitationPlan | None = None
        #: the pieces cut short, by index: piece label, t (s), remaining s, excursion (m)
        self.cut: dict[int, dict[str, float | str]] = {}

    def __call__(self, proc: Procedures) -> Outcome:
        link = proc.link()
        st = link.telemetry()
        if not st.armed:
            raise SessionError("not armed/airborne: arm() and takeoff() first")
        x0 = st.state_enu()
        plan = self.plan = self._plan_fn(np.array([x0[0], x0[1], x0[2], x0[3]]))
        hover = plan.hover
        orbit = (f"; orbits at {plan.orbit_amplitude:.2f} x u_max" if plan.orbit_amplitude
                 else "; no room for the low-frequency orbits: left out (the fitted gain is "
                 "the fast pieces' one)")
        proc.emit(
            "excitation",
            f"excitation planned: {plan.excitation.duration:.1f} s at {plan.amplitude:.2f} x "
            f"u_max around {np.round(hover[:3], 2).tolist()} (planned excursion "
            f"{np.round(plan.excursion[:3], 2).tolist()} m){orbit}",
            amplitude=plan.amplitude,
            orbit_amplitude=plan.orbit_amplitude,
            duration_s=plan.excitation.duration,
            excursion=plan.excursion.tolist(),
        )
        proc.enter_offboard(lambda _x: hover)
        self._stream(proc, plan)
        proc.hold_mode()
        proc.set_phase(Phase.HOLD)
        proc.emit("excitation_done", "excitation finished; holding")
        proc.wait_vehicle(proc.mission.plan.hold_s)
        return Outcome.COMPLETED

    def _command(self, proc: Procedures, plan: ExcitationPlan, t: float,
                 x: np.ndarray) -> tuple[np.ndarray, str]:
        """(u, status) at excitation time ``t`` (s) and state ``x``: the piece's command, or
        station keeping during holds and for the rest of a cut piece (module docstring)."""
        exc, hover = plan.excitation, plan.hover
        u = proc.station_keep_u(x, hover)
        for i, p in enumerate(exc.pieces):
            if not p.t0 <= t < p.t1:
                continue
            if p.kind == PieceKind.HOLD:
                return u, PieceKind.HOLD
            label = f"{p.kind}:{AXES[p.axis]}"
            limit = CUT_FRACTION * proc.limits.max_tracking_error
            dist = float(np.linalg.norm(x[0:3] - hover[0:3]))
            if i not in self.cut and dist > limit:
                self.cut[i] = {"piece": label, "t_s": round(t, 3),
                               "remaining_s": round(p.t1 - t, 3),
                               "excursion_m": round(dist, 3)}
                proc.emit("excitation_cut",
                          f"excitation piece {label} cut {t - p.t0:.1f} s in: the vehicle is "
                          f"{dist:.2f} m from the hover point (cut at {limit:.2f} m, "
                          f"{CUT_FRACTION:.0%} of max_tracking_error); station keeping for "
                          f"the rest of it ({p.t1 - t:.1f} s)", "warning", **self.cut[i])
            if i in self.cut:
                return u, f"cut:{label}"
            ue = exc(t)
            u[p.axis] = ue[p.axis]
            if p.kind == PieceKind.ORBIT:  # open loop with yaw; the other horizontal: 0
                u[3] = ue[3]
                u[1 - p.axis] = 0.0
            return u, label
        return u, PieceKind.HOLD

    def _stream(self, proc: Procedures, plan: ExcitationPlan) -> None:
        state, link = proc.state, proc.link()
        exc, hover = plan.excitation, plan.hover
        delta_ms = proc.delta * 1000.0
        st0 = link.telemetry()
        t0_ms = float(st0.lpn_time_ms or 0)
        next_ms = t0_ms
        last_ms = t0_ms
        proc.set_phase(Phase.TRACKING)
        zero4 = np.zeros(4)
        while True:
            proc.check()
            st = proc.wait_state(next_ms)
            if st is None:
                cur = link.telemetry()
                if telemetry_lost(
                    last_state_ms=last_ms,
                    vehicle_ms=cur.vehicle_time_ms,
                    last_rx_wall=cur.vehicle_time_wall,
                    now_wall=link.now_wall(),
                    telemetry_timeout_s=proc.limits.telemetry_timeout_s,
                ):
                    proc.emit("telemetry_lost", "telemetry lost during the excitation: no "
                              "setpoints sent; the vehicle's failsafe is in charge", "critical")
                    raise Interrupted(Interrupt.TELEMETRY_LOST)
                continue
            if not proc.in_external(st):
                reason = f"vehicle left OFFBOARD during the excitation (now {st.mode_name})"
                state.set_reason(reason)
                proc.emit("left_offboard", reason, "critical")
                raise Interrupted(Interrupt.LEFT_OFFBOARD)
            t_ms = float(st.lpn_time_ms)
            last_ms = t_ms
            t = (t_ms - t0_ms) / 1000.0
            if t >= exc.duration:
                return
            x = st.state_enu()
            u, kind = self._command(proc, plan, t, x)
            dec, age_v, age_w = proc.send_gated(u, st, x, hover, t_ms / 1000.0)
            with state.lock:
                state.steps += 1
                state.t_ref = t
                steps = state.steps
            proc.record.log_step(
                StepRow(
                    step=steps, t_vehicle_s=t_ms / 1000.0, t_ref_s=t, phase="excite", x=x,
                    ref_eta=hover, ref_eta_dot=zero4, u_sent=dec.u, u_nmpc=u,
                    h=np.full(4, math.nan), V=math.nan, margin=math.nan, solve_ms=math.nan,
                    iterations=0, status=f"excite:{kind}", fallback=False, fallback_reason="",
                    deadline_missed=False, safety_action=dec.action, age_vehicle_s=age_v,
                    age_wall_s=age_w,
                )
            )
            if dec.action != GateAction.CONTINUE:
                raise Interrupted(Interrupt.for_limit(dec.action))
            next_ms = t_ms + 0.75 * delta_ms  # telemetry at >= 2/delta


def fly_excitation(
    mission: Mission,
    connect_url: str,
    out_dir: str | Path | None = None,
    *,
    plan_fn: Callable[[np.ndarray], ExcitationPlan] | None = None,
    signing_key: bytes | None = None,
    time_scale: float = 1.0,
    on_event: Callable[[SessionEvent], None] | None = None,
    on_session: Callable[[FlightSession], None] | None = None,
    connect_timeout_s: float = 15.0,
    link_factory: LinkFactory | None = None,
    lockstep: bool = False,
) -> RunResult:
    """Fly the identification flight end to end, headless, as :func:`gcs.engine.run_mission`
    flies a mission: connect, preflight, arm, take off, excitation (``plan_fn(hover)``, default
    :func:`plan_excitation` with its defaults), hold, land; writes the run directory (tlog,
    control.csv, events, summary.json with the excitation's amplitude and duration).
    ``lockstep``: fly on lockstep grants; LockstepMismatch (at connect) propagates."""
    plan_fn = plan_fn or (lambda hv: plan_excitation(mission, hv))
    flight = ExcitationFlight(plan_fn)
    session = FlightSession(
        mission, connect_url, out_dir, signing_key=signing_key, time_scale=time_scale,
        on_event=on_event, connect_timeout_s=connect_timeout_s, link_factory=link_factory,
        lockstep=lockstep,
    )
    if on_session is not None:
        on_session(session)
    result, reason = Result.FAILED, ""
    start = Start()
    try:
        start_flight(session, start)
        outcome = session.run_procedure(flight, "excitation")
        if outcome == Outcome.COMPLETED:
            session.land()
            result, reason = Result.COMPLETED, "excitation flown"
        else:
            snap = session.snapshot()
            result = Result.ABORTED
            reason = snap.reason or snap.tripped or f"excitation ended: {outcome}"
            if can_command(session):
                session.land(after_s=mission.plan.hold_s)
    except LockstepMismatch:
        session.close()
        raise
    except ExcitationError as exc:
        reason, result = str(exc), Result.ABORTED
        session.note("failed", reason, "critical")
        if can_command(session):
            session.land()
    except Exception as exc:  # a failed command, a dead link or an internal error
        result, reason = fail_flight(session, exc, reason, start.airborne,
                                     "identification flight")
    extra = {}
    if flight.plan is not None:
        extra = {"excitation": {"amplitude": flight.plan.amplitude,
                                "orbit_amplitude": flight.plan.orbit_amplitude,
                                "duration_s": flight.plan.excitation.duration,
                                "hover_enu": flight.plan.hover.tolist(),
                                "excursion": flight.plan.excursion.tolist(),
                                "cut": list(flight.cut.values())}}
    return finish_flight(session, result, reason, start, **extra)
