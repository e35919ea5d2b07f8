"""The NMPC tracking loop: one setpoint per control period of vehicle time.

The loop is clocked by vehicle time: it waits for LOCAL_POSITION_NED whose ``time_boot_ms``
is at least one period past the previous step's grid tick, so a vehicle running ``--speed K``
faster than real time is controlled at its own ``delta``. The grid is ``t0 + k delta``
(vehicle time, t0 = the OFFBOARD start); :func:`next_tick` places each state on it and
counts the periods it skipped. Nominal time t = 0 at the confirmed OFFBOARD start; a pause
moves the origin by the paused time, so the reference resumes where it stopped. The mission's
reference is sampled at the governed reference time s (:mod:`gcs.engine.progress`: a C1 start
ramp and the progress governor, ``[plan]`` keys), the NMPC given it as a function of t over its
horizon (:class:`gcs.engine.progress.GovernedReference`); tracking ends when s reaches the
planned duration. A planned route (``progress`` False) is flown at s = t.

A controller exception gives the certified fallback (saturated h(x)), flagged; a step whose
own latency (state received -> setpoint ready, vehicle time) exceeds one period sends the
fallback at the newest state instead. A controller with a ``guard_fallback(x, u)`` (a fleet
vehicle's, which removes what closes on a near neighbour) filters both fallbacks. Telemetry
lost (:func:`gcs.engine.clock.telemetry_lost`) stops the stream: the vehicle's offboard-loss
failsafe is then in charge.

Around the controller (:class:`gcs.engine.estimation.LoopEstimator`, the mission's
``[controller]`` keys): a wind observer (``controller.disturbance``, on by default, time constant
``disturbance_time_constant``; the session's, :attr:`Procedures.observer`, fed since the
take-off by the station-keeping streams) is fed every measured state and the input the vehicle
applied since the previous one; its estimate goes to the NMPC as ``wind_enu`` (offset-free
tracking under a steady wind) and to control.csv. With ``delay_compensation`` (default: on when
``[vehicle] delay`` > 0) the measured state is predicted over the delay d with the commands
already sent (``controller.delay``) and the NMPC solves from it at nominal time t + d (the
reference at s advanced over d at the current rate): the command computed now acts from t + d
on. The record keeps the measured state and the reference
at t (the tracking error is the real one).

Before t = 0, when the vehicle is near the reference's start (within
:data:`PRESTREAM_TO_START_M`), the pre-stream holds that start rather than where the take-off
left it, with the observer's wind fed forward (the station-keeping law flies
kp (target - p) - w_hat), and, with the estimate on, keeps station there until settled
(:meth:`Tracker._settle`): a steady wind otherwise leaves a position-hold law w / kp downwind
of its target.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from controller.lyapunov import auxiliary_law, lyapunov_value, saturate
from controller.reference import Reference, RefSample
from controller.simulate import Controller
from controller.theorem import Theorem1Result, theorem1_check
from gcs.engine.clock import telemetry_lost
from gcs.engine.estimation import LoopEstimator, takes_wind
from gcs.engine.procedures import Procedures
from gcs.engine.progress import GovernedReference, ProgressGovernor, behind_m
from gcs.engine.types import Interrupt, Interrupted, Outcome, Phase, SessionError
from gcs.link import TelemetryState, VehicleLink
from gcs.plan.flight import TRANSIT_TOL_M
from gcs.record import StepRow
from gcs.safety import GateAction, GateDecision

#: the loop not coming round for this long (wall s; at least STALL_GAP_PERIODS control
#: periods of wall time) is looked at as a possible station stall (:meth:`Tracker._after_gap`)
STALL_GAP_WALL_S = 0.3
STALL_GAP_PERIODS = 3
#: wall s given to the receive thread and the watchdog after such a gap (they ran too late)
STALL_GRACE_S = 0.05
#: the longest the telemetry-lost rule waits for the watchdog's next look (wall s)
STALL_WAIT_WATCHDOG_S = 0.5
#: a vehicle leaving OFFBOARD within this long (wall s) of a station stall is blamed on it
STALL_BLAME_WALL_S = 2.0

#: The pre-stream holds the reference's start instead of the current position when the
#: vehicle is within this distance of it on every axis (m).
PRESTREAM_TO_START_M = 1.5
#: Settling at the reference start before t = 0 (disturbance estimate on only): within this
#: distance (m), slower than this (m/s), at most this long (s of vehicle time).
SETTLE_TOL_M = 0.1
SETTLE_SPEED = 0.15
SETTLE_MAX_S = 6.0
@dataclass(frozen=True)
class Tick:
    """A state placed on the control grid: the next grid tick to wait for (``tick_ms``), the
    earliest vehicle time the state for it may have (``next_ms``) and the grid ticks passed
    without a step (``missed``)."""

    tick_ms: float
    next_ms: float
    missed: int


def next_tick(
    tick_ms: float, t_state_ms: float, delta_ms: float, tol_ms: float, first: bool
) -> Tick:
    """Place a state at vehicle time ``t_state_ms`` (ms) on the grid ``t0 + k delta_ms``.

    ``tick_ms`` is the grid tick being waited for; a state up to ``tol_ms`` early counts for
    its tick. The state answers the last tick at or before ``t_state_ms + tol_ms``; the ticks
    from ``tick_ms`` up to that one are missed periods (``first``: none counted before the
    first step). Returns the tick after the answered one."""
    k = max(1, math.floor((t_state_ms + tol_ms - tick_ms) / delta_ms) + 1)
    new_tick = tick_ms + k * delta_ms
    return Tick(new_tick, new_tick - tol_ms, 0 if first else k - 1)


def constraint_column(rec: Any) -> str:
    """control.csv's ``constraint``: what the step imposed of (1d) (``controller.step``),
    ``+guarded`` appended when a fleet's separation guard changed its command; "" without a
    record."""
    if rec is None:
        return ""
    text = str(getattr(rec, "constraint", ""))
    return f"{text}+guarded" if getattr(rec, "guarded", False) else text


def theorem_at_start(proc: Procedures, x0: np.ndarray) -> Theorem1Result | None:
    """Theorem 1 at the measured state at t = 0 (reported, never blocking); the result. The
    reference's Lemma 1 bounds are those of the reference as flown at full rate after the start
    ramp (:class:`gcs.engine.progress.GovernedReference` with g = 1: the ramp adds
    eta_r_dot sddot to the acceleration); a governor rate g < 1 only lowers them, its slew adds
    at most |eta_r_dot| ``slew_per_s``, not counted."""
    try:
        T = proc.mission.plan.timing.start_ramp_s
        ref = GovernedReference(proc.mission.reference, 0.0, 0.0, 1.0, 0.0, T)
        res = theorem1_check(
            proc.model,
            proc.gains,
            ref.bounds(0.0, proc.mission.plan.track_duration_s + 0.5 * T),
            x0,
            ref.sample(0.0),
        )
    except Exception as exc:
        proc.emit("theorem1", f"Theorem 1 not evaluated at the start state: {exc}", "warning")
        return None
    verdict = (
        "holds"
        if res.satisfied
        else "not certified (advisory): the paper's sufficient condition for recursive "
        "feasibility fails here, so feasibility is not guaranteed in advance"
    )
    proc.emit(
        "theorem1",
        f"Theorem 1 at the measured start state: margin {res.margin:+.3f}, {verdict}",
        "info" if res.satisfied else "warning",
        margin=float(res.margin),
        satisfied=bool(res.satisfied),
        terms=dict(res.terms),
    )
    return res


class Tracker:
    """Runs one mission's tracking on the control thread (see the module docstring)."""

    def __init__(self, proc: Procedures, controller: Controller) -> None:
        self.proc = proc
        self.controller = controller
        self.theorem_at_start: Theorem1Result | None = None
        self._converged = True
        self._stalls_said = 0  # station stalls reported (FlightState.stalls[:n])
        self._wind_kw = takes_wind(controller)
        #: the mission reference's clock of the last :meth:`track` with ``progress``
        self.governor: ProgressGovernor | None = None
        self.estimator = LoopEstimator(
            proc.mission.estimation, proc.model, self._wind_kw, proc.observer
        )

    def _guarded(self, x: np.ndarray, u_fallback: np.ndarray) -> np.ndarray:
        """The loop's fallback command at state ``x``, through the controller's
        ``guard_fallback(x, u)`` when it has one (a fleet vehicle's separation guard,
        :class:`gcs.fleet.board.FleetController`), else as given."""
        guard = getattr(self.controller, "guard_fallback", None)
        return u_fallback if guard is None else np.asarray(guard(x, u_fallback), dtype=float)

    def fly(self) -> Outcome:
        """Pre-stream, OFFBOARD, track for the planned time, Hold for ``plan.hold_s``."""
        proc = self.proc
        link = proc.link()
        st = link.telemetry()
        if not st.armed:
            raise SessionError("not armed/airborne: arm() and takeoff() first")
        ref = proc.mission.reference
        duration = float(proc.mission.plan.track_duration_s)
        with proc.state.lock:
            proc.state.t_ref = 0.0
        ref0 = ref.sample(0.0)
        x_now = st.state_enu()
        hold_target = np.array([x_now[0], x_now[1], x_now[2], x_now[3]])
        at_start = bool(np.all(np.abs(ref0.eta[0:3] - x_now[0:3]) <= PRESTREAM_TO_START_M))
        if at_start:
            # close to the reference's start: hold that (the wind may have moved us off it)
            hold_target[0:3] = ref0.eta[0:3]
        target_fn = self._prestream_target(hold_target)
        proc.enter_offboard(target_fn)
        if at_start and self.estimator.observer is not None:
            self._settle(target_fn, ref0.eta[0:3])
        st = link.telemetry()
        with proc.state.lock:
            proc.state.t_offset_s = (st.lpn_time_ms or 0) / 1000.0
        self.theorem_at_start = theorem_at_start(proc, st.state_enu())
        proc.emit(
            "tracking",
            f"tracking started (t = 0 at vehicle time {proc.state.t_offset_s:.3f} s); "
            f"reference starts at {np.round(ref0.eta, 2).tolist()}",
        )
        try:
            t_ref = self.track(duration)
        finally:
            proc.end_stream()
        proc.hold_mode()
        proc.set_phase(Phase.HOLD)
        lost = 0.0 if self.governor is None else self.governor.time_lost_s
        proc.emit(
            "tracking_done",
            f"tracking finished at reference time {t_ref:.2f} s ({lost:.2f} s behind the "
            f"nominal clock: start ramp and governor); holding {proc.mission.plan.hold_s:.1f} s",
            time_lost_s=float(lost),
        )
        proc.wait_vehicle(proc.mission.plan.hold_s)
        return Outcome.COMPLETED

    def _settle(self, target_fn: Callable[[np.ndarray], np.ndarray], start: np.ndarray) -> None:
        """In OFFBOARD, keep station at the reference's start (wind fed forward) until the
        vehicle is within :data:`SETTLE_TOL_M` of it and slower than :data:`SETTLE_SPEED`, at
        most :data:`SETTLE_MAX_S` of vehicle time: in a steady wind the position-hold law
        alone leaves the vehicle w / kp downwind, and the estimate needs a few T to settle."""
        proc = self.proc
        t_end: dict[str, float] = {}

        def settled(_st: TelemetryState, x: np.ndarray, elapsed: float) -> bool:
            if float(np.linalg.norm(x[0:3] - start)) <= SETTLE_TOL_M and float(
                np.linalg.norm(x[4:7])
            ) <= SETTLE_SPEED:
                t_end["t"] = elapsed
                return True
            return elapsed >= SETTLE_MAX_S

        proc.stream_simple(target_fn, settled, SETTLE_MAX_S + 1.0, "settle at the start",
                           require_offboard=True)
        if "t" not in t_end:
            proc.emit("settle", f"not within {SETTLE_TOL_M} m of the reference start after "
                      f"{SETTLE_MAX_S:.0f} s: tracking starts anyway", "warning")

    def _prestream_target(self, hold: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """The pre-stream's station-keeping target: ``hold`` (the stream feeds the session's
        observer and flies against its estimated wind, :meth:`Procedures.stream_simple`)."""
        return lambda _x: hold

    def pause(self) -> None:
        """Hold until RESUME (ABORT/LAND/CLOSE still taken), then re-enter OFFBOARD holding
        the current position and shift the reference origin by the paused vehicle time; the
        reference clock's start ramp begins again (the vehicle resumes from a hover)."""
        proc = self.proc
        link = proc.link()
        proc.hold_mode()
        proc.set_phase(Phase.PAUSED)
        paused_at = (link.telemetry().lpn_time_ms or 0) / 1000.0
        proc.emit("paused", f"paused at t = {proc.state.t_ref:.2f} s (Hold)")
        deadline = time.monotonic() + 24 * 3600.0
        while time.monotonic() < deadline:
            proc.check((Interrupt.ABORT, Interrupt.LAND))
            if proc.interrupts.take(Interrupt.RESUME):
                break
            link.wait_for(lambda _s: False, 0.02)  # 20 ms; in lockstep the vehicle's time
        x = link.telemetry().state_enu()
        hold = np.array([x[0], x[1], x[2], x[3]])
        proc.enter_offboard(lambda _x: hold)
        resumed_at = (link.telemetry().lpn_time_ms or 0) / 1000.0
        with proc.state.lock:
            proc.state.t_offset_s += resumed_at - paused_at
        if self.governor is not None:
            self.governor.restart_ramp()
        proc.set_phase(Phase.TRACKING)
        proc.emit("resumed", f"resumed at t = {proc.state.t_ref:.2f} s")

    def track(
        self,
        duration: float,
        ref: Reference | None = None,
        step_phase: str = "track",
        progress: bool = True,
    ) -> float:
        """The NMPC loop over ``ref`` (default: the mission's reference) for ``duration`` s of
        reference time from ``state.t_offset_s``; returns the reference time reached.
        ``step_phase`` is control.csv's ``phase`` (``track``, or a route's flight phase);
        ``progress``: the mission clock (snapshot progress) follows this loop and the reference
        time is governed (:attr:`governor`, the mission's ``[plan]`` timing); else s = t."""
        proc, state = self.proc, self.proc.state
        link = proc.link()
        ref = proc.mission.reference if ref is None else ref
        delta_ms = proc.delta * 1000.0
        tol_ms = delta_ms / 4.0  # telemetry comes at >= 2/delta: accept a sample this early
        st = link.telemetry()
        tick_ms = float(st.lpn_time_ms or 0)
        next_ms = tick_ms - tol_ms
        last_state_ms = tick_ms
        self.estimator.seed(tick_ms / 1000.0, state.last_u_sent)
        proc.set_phase(Phase.TRACKING)
        gov = self._start_governor(ref, st) if progress else None
        t_ref = 0.0
        gap_wall_s = max(STALL_GAP_WALL_S, STALL_GAP_PERIODS * proc.delta / proc.time_scale)
        pass_wall = time.monotonic()
        while True:
            try:
                proc.check()
            except Interrupted as it:
                if it.kind != Interrupt.PAUSE:
                    raise
                tick_ms = last_state_ms = self._pause_and_resume(link)
                next_ms = tick_ms - tol_ms
                pass_wall = time.monotonic()
                continue
            st_new = proc.wait_state(next_ms)
            if time.monotonic() - pass_wall > gap_wall_s and not link.lockstep:
                st_new = self._after_gap(link, pass_wall, st_new)
            elif len(state.stalls) > self._stalls_said:  # one the watchdog kept late
                self._report_stalls(link)
            pass_wall = time.monotonic()
            if st_new is None:
                self._raise_if_telemetry_lost(link, last_state_ms)
                continue
            st = st_new
            if not proc.in_external(st):
                self._left_external(st)
            t_state_ms = float(st.lpn_time_ms)
            last_state_ms = t_state_ms
            tick = next_tick(tick_ms, t_state_ms, delta_ms, tol_ms, first=state.steps == 0)
            if tick.missed:
                with state.lock:
                    state.missed_periods += tick.missed
            tick_ms, next_ms = tick.tick_ms, tick.next_ms
            t_nom = t_state_ms / 1000.0 - state.t_offset_s
            t_ref = t_nom if gov is None else gov.advance(t_nom)
            if t_ref >= duration:
                break
            self._step(st, t_state_ms, t_nom, t_ref, ref, delta_ms, step_phase, progress, gov)
        return t_ref

    def _start_governor(self, ref: Reference, st: TelemetryState) -> ProgressGovernor:
        """The mission clock for this loop (:attr:`governor`), and whether the vehicle starts
        on the reference (else a transit onto it is announced)."""
        proc = self.proc
        gov = self.governor = ProgressGovernor(
            proc.mission.plan.timing, proc.model, obstacles=list(proc.mission.obstacles)
        )
        self._converged = bool(
            np.linalg.norm(ref.sample(0.0).eta[0:3] - st.state_enu()[0:3]) < TRANSIT_TOL_M
        )
        if not self._converged:
            proc.emit("flight_phase", "transit: converging onto the reference", phase="transit")
        return gov

    def _pause_and_resume(self, link: VehicleLink) -> float:
        """PAUSE taken: hold until resumed (:meth:`pause`); the vehicle time (ms) the loop's
        grid restarts from."""
        self.pause()
        self.estimator.paused()
        return float(link.telemetry().lpn_time_ms or 0)

    def _after_gap(self, link: VehicleLink, since_wall: float,
                   st_new: TelemetryState | None) -> TelemetryState | None:
        """The loop did not come round for several periods of wall time (since monotonic
        ``since_wall``): the station may have been stopped, its telemetry then waiting as a
        backlog. A moment (:data:`STALL_GRACE_S`, at most half a period of wall time) for the
        receive thread to drain it and for the watchdog to see its own gap; when it did, the
        stall is reported and the loop goes on from the newest state, never one of the
        backlog (else from ``st_new``, as without a gap)."""
        proc = self.proc
        time.sleep(min(STALL_GRACE_S, 0.5 * proc.delta / proc.time_scale))
        self._report_stalls(link)
        if st_new is None or proc.state.stall_since(since_wall) is None:
            return st_new
        newest = link.telemetry()
        return newest if (newest.lpn_time_ms or 0) >= (st_new.lpn_time_ms or 0) else st_new

    def _report_stalls(self, link: VehicleLink) -> None:
        """A ``station_stall`` event (warning) for each stall the watchdog kept and this loop
        has not reported yet."""
        proc = self.proc
        with proc.state.lock:
            new = proc.state.stalls[self._stalls_said:]
            self._stalls_said += len(new)
        for _end, wall_s in new:
            proc.emit(
                "station_stall",
                f"the station did not run for {wall_s:.2f} s (wall): no setpoint meanwhile; "
                "continuing from the newest state",
                "warning",
                wall_s=round(wall_s, 3),
                t_vehicle_now_s=(link.telemetry().lpn_time_ms or 0) / 1000.0,
            )

    def _raise_if_telemetry_lost(self, link: VehicleLink, last_state_ms: float) -> None:
        """No new state this period: :class:`Interrupted` (TELEMETRY_LOST, said) when the
        telemetry is lost (:func:`gcs.engine.clock.telemetry_lost`), else nothing. A station
        stall is no link silence: the wall time it lasted does not count, and before calling
        the telemetry lost the watchdog's next look is waited for (it records a stall) and
        the receive thread gets :data:`STALL_GRACE_S` to drain a backlog."""
        proc = self.proc
        if not self._telemetry_lost(link, last_state_ms):
            return
        if not link.lockstep:  # was it this process that stopped? the watchdog knows
            proc.state.watchdog_looked_after(time.monotonic(), STALL_WAIT_WATCHDOG_S)
            time.sleep(STALL_GRACE_S)
            if not self._telemetry_lost(link, last_state_ms):
                return
        ap = proc.autopilot
        proc.emit(
            "telemetry_lost",
            "telemetry lost: no setpoints sent; "
            + (
                "the vehicle's offboard-loss failsafe is in charge"
                if ap.vehicle_stream_failsafe
                else f"{ap.name} flies the last setpoint for "
                f"{ap.stream_timeout_param}, then hovers: commanding "
                f"{ap.hold_name} (failsafe of the station)"
            ),
            "critical",
        )
        raise Interrupted(Interrupt.TELEMETRY_LOST)

    def _telemetry_lost(self, link: VehicleLink, last_state_ms: float) -> bool:
        cur = link.telemetry()
        last_rx = cur.vehicle_time_wall
        stall = self.proc.state.stall_since(last_rx if last_rx is not None else 0.0)
        if stall is not None and last_rx is not None:
            last_rx = max(last_rx, stall[0])
        return telemetry_lost(  # a state that arrived since the wait gave up is no loss
            last_state_ms=max(last_state_ms, float(cur.lpn_time_ms or 0)),
            vehicle_ms=cur.vehicle_time_ms,
            last_rx_wall=last_rx,
            now_wall=link.now_wall(),
            telemetry_timeout_s=self.proc.limits.telemetry_timeout_s,
        )

    def _left_external(self, st: TelemetryState) -> None:
        """The vehicle left the external mode: the reason recorded and said (with the
        station's stall, when one ended within :data:`STALL_BLAME_WALL_S` before), then
        :class:`Interrupted` (LEFT_OFFBOARD)."""
        proc = self.proc
        stall = proc.state.stall_since(time.monotonic() - STALL_BLAME_WALL_S)
        after = "" if stall is None else (
            f" after the station stalled {stall[1]:.2f} s (wall): no setpoints meanwhile")
        reason = (
            f"vehicle left {proc.autopilot.external_name} (now {st.mode_name}){after}: its "
            "failsafe or a pilot took over; mission stopped"
        )
        proc.state.set_reason(reason)
        proc.emit("left_offboard", reason, "critical")
        proc.safety.record_external(
            "left_offboard", "critical", reason, (st.lpn_time_ms or 0) / 1000.0
        )
        raise Interrupted(Interrupt.LEFT_OFFBOARD)

    def _step(
        self,
        st: TelemetryState,
        t_state_ms: float,
        t_nom: float,
        t_ref: float,
        ref: Reference,
        delta_ms: float,
        step_phase: str = "track",
        progress: bool = True,
        gov: ProgressGovernor | None = None,
    ) -> None:
        """One control period at nominal time ``t_nom`` and reference time ``t_ref`` (s, = the
        governor's s, or ``t_nom`` without one): decide the rate, solve, gate, send, log."""
        proc = self.proc
        link = proc.link()
        x = st.state_enu()
        if gov is not None:
            r_base = ref.sample(t_ref)
            gov.update(behind_m(r_base, x, gov.timing.measure), r_base, self.estimator.wind)
            ref = gov.reference(ref)  # a function of nominal time from here on
        r = ref.sample(t_nom)
        if progress and not self._converged and np.linalg.norm(r.eta[0:3] - x[0:3]) < (
            TRANSIT_TOL_M
        ):
            self._converged = True
            proc.emit("flight_phase", f"on the reference at t = {t_ref:.2f} s: tracking",
                      phase="tracking")
        sol = self._solve(x, r, ref, t_nom, t_state_ms / 1000.0)
        # deadline: this loop's own latency (state received -> setpoint ready), in vehicle
        # time, must stay within one period; transport latency is not the loop's fault
        late_ms = (time.monotonic() - (st.lpn_wall or time.monotonic())) * 1000.0 * proc.time_scale
        # in lockstep the world waits for this step: a period cannot be missed
        deadline_missed = late_ms > delta_ms and not link.lockstep
        u_out, st_send, x_send = sol.u_nmpc, st, x
        if deadline_missed:
            st_send = link.telemetry()
            x_send = st_send.state_enu()
            t_send_ref = (st_send.lpn_time_ms or t_state_ms) / 1000.0 - proc.state.t_offset_s
            u_out = self._guarded(x_send, saturate(
                auxiliary_law(x_send, ref.sample(t_send_ref), proc.model, proc.gains), proc.u_max
            ))
        dec, age_v, age_w = proc.send_gated(
            u_out,
            st_send,
            x_send,
            r.eta,
            t_state_ms / 1000.0,
            h_saturated=sol.h_sat,
            controller_fallback=sol.fallback,
            fallback_reason=sol.fallback_reason,
            deadline_missed=deadline_missed,
        )
        loop_ms = (time.monotonic() - (st.lpn_wall or time.monotonic())) * 1000.0
        if dec.u is not None:
            self.estimator.sent(t_state_ms / 1000.0, dec.u)
        self._log_step(st, t_state_ms, t_nom, t_ref, x, r, sol, dec, (age_v, age_w, loop_ms),
                       deadline_missed, step_phase, progress, gov)
        if dec.action != GateAction.CONTINUE:
            raise Interrupted(Interrupt.for_limit(dec.action))

    def _solve(self, x: np.ndarray, r: RefSample, ref: Reference, t_nom: float,
               t_meas: float) -> _Solved:
        """The observer fed, the state predicted over the delay, the NMPC solved (with the
        wind estimate if it takes one); a controller exception gives the certified fallback
        (saturated h(x), guarded), flagged."""
        proc, est = self.proc, self.estimator
        t_solve0 = time.monotonic()
        try:
            x = est.consistent(t_meas, x)
            wind = est.observe(t_meas, x)
            x_solve = est.predict(t_meas, x)
            t_solve = t_nom + est.delay_s if est.comp is not None else t_nom
            if self._wind_kw and wind is not None:
                rec = self.controller.step(x_solve, t_solve, ref, wind_enu=wind)
            else:
                rec = self.controller.step(x_solve, t_solve, ref)
            h = np.asarray(rec.h, dtype=float)
            return _Solved(
                rec, np.asarray(rec.u, dtype=float), h,
                saturate(h, proc.u_max),  # rec.h_saturated is a flag
                bool(rec.fallback), str(rec.fallback_reason or ""), float(rec.solve_ms),
                str(rec.status), int(rec.iterations), float(rec.V), float(rec.margin))
        except Exception as exc:  # controller crash: certified fallback, flagged
            h = auxiliary_law(x, r, proc.model, proc.gains)
            h_sat = saturate(h, proc.u_max)
            return _Solved(
                None, self._guarded(x, h_sat), h, h_sat, True, f"controller error: {exc}",
                (time.monotonic() - t_solve0) * 1000.0, "error", 0,
                lyapunov_value(x, r, proc.gains), 0.0)

    def _log_step(self, st: TelemetryState, t_state_ms: float, t_nom: float, t_ref: float,
                  x: np.ndarray, r: RefSample, sol: _Solved, dec: GateDecision,
                  ages: tuple[float, float, float], deadline_missed: bool, step_phase: str,
                  progress: bool, gov: ProgressGovernor | None) -> None:
        """The step counted in the shared flight state and written to control.csv; ``ages``:
        the state's age at send in vehicle s and wall s, and the step's latency (wall ms,
        state received -> setpoint sent)."""
        proc, state, est = self.proc, self.proc.state, self.estimator
        age_v, age_w, loop_ms = ages
        with state.lock:
            state.steps += 1
            if progress:
                state.t_ref = t_ref
            state.last_step = sol.rec
            state.wind_estimate = est.wind
            if math.isfinite(sol.solve_ms):
                state.solve_ms.append(sol.solve_ms)
            steps = state.steps
        proc.record.log_step(
            StepRow(
                step=steps,
                t_vehicle_s=t_state_ms / 1000.0,
                t_ref_s=t_ref,
                phase=step_phase,
                t_nominal_s=t_nom,
                ref_rate=1.0 if gov is None else gov.rate,
                x=x,
                ref_eta=r.eta,
                ref_eta_dot=r.eta_dot,
                u_sent=dec.u,
                u_nmpc=sol.u_nmpc,
                h=sol.h,
                V=sol.V,
                margin=sol.margin,
                solve_ms=sol.solve_ms,
                iterations=sol.iterations,
                status=sol.status,
                fallback=sol.fallback or deadline_missed,
                fallback_reason=("missed deadline" if deadline_missed else sol.fallback_reason),
                deadline_missed=deadline_missed,
                safety_action=dec.action,
                age_vehicle_s=age_v,
                age_wall_s=age_w,
                constraint=constraint_column(sol.rec),
                wind_estimate=est.wind,
                loop_ms=loop_ms,
            )
        )


class _Solved(NamedTuple):
    """One step's controller output: the record (None when the controller raised), u, h and
    saturated h (m/s, rad/s), the fallback flag and reason, solve time (ms), status,
    iterations, V and the Theorem 1 margin."""

    rec: Any
    u_nmpc: np.ndarray
    h: np.ndarray
    h_sat: np.ndarray
    fallback: bool
    fallback_reason: str
    solve_ms: float
    status: str
    iterations: int
    V: float
    margin: float
