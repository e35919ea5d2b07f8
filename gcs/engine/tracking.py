"""The NMPC tracking loop: one setpoint per control period of vehicle time.

The loop is clocked by vehicle time: it waits for LOCAL_POSITION_NED whose ``time_boot_ms``
is at least one period past the previous step's grid tick, so a vehicle running ``--speed K``
faster than real time is controlled at its own ``delta``. The grid is ``t0 + k delta``
(vehicle time, t0 = the OFFBOARD start); :func:`next_tick` places each state on it and
counts the periods it skipped. Reference time t = 0 at the confirmed OFFBOARD start; a pause
moves the origin by the paused time, so the reference resumes where it stopped.

A controller exception gives the certified fallback (saturated h(x)), flagged; a step whose
own latency (state received -> setpoint ready, vehicle time) exceeds one period sends the
fallback at the newest state instead. Telemetry lost (:func:`gcs.engine.clock.telemetry_lost`)
stops the stream: the vehicle's offboard-loss failsafe is then in charge.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from controller.lyapunov import auxiliary_law, lyapunov_value, saturate
from controller.reference import Reference
from controller.simulate import Controller
from controller.theorem import Theorem1Result
from gcs.engine.clock import telemetry_lost
from gcs.engine.procedures import Procedures
from gcs.engine.types import Interrupt, Interrupted, Outcome, Phase, SessionError
from gcs.link import TelemetryState
from gcs.record import StepRow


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


def theorem_at_start(proc: Procedures, x0: np.ndarray) -> Theorem1Result | None:
    """Theorem 1 at the measured state at t = 0 (reported, never blocking); the result."""
    try:
        from controller.theorem import theorem1_check

        ref = proc.mission.reference
        res = theorem1_check(
            proc.model,
            proc.gains,
            ref.bounds(0.0, proc.mission.plan.track_duration_s),
            x0,
            ref.sample(0.0),
        )
    except Exception as exc:
        proc.emit("theorem1", f"Theorem 1 not evaluated at the start state: {exc}", "warning")
        return None
    verdict = (
        "holds"
        if res.satisfied
        else "NOT met: the paper's recursive-feasibility guarantee does not hold for this flight"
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
        proc.enter_offboard(lambda _x: hold_target)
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
        proc.emit(
            "tracking_done",
            f"tracking finished at t = {t_ref:.2f} s; holding {proc.mission.plan.hold_s:.1f} s",
        )
        proc.wait_vehicle(proc.mission.plan.hold_s)
        return Outcome.COMPLETED

    def pause(self) -> None:
        """Hold until RESUME (ABORT/LAND/CLOSE still taken), then re-enter OFFBOARD holding
        the current position and shift the reference origin by the paused vehicle time."""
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
            time.sleep(0.02)
        x = link.telemetry().state_enu()
        hold = np.array([x[0], x[1], x[2], x[3]])
        proc.enter_offboard(lambda _x: hold)
        resumed_at = (link.telemetry().lpn_time_ms or 0) / 1000.0
        with proc.state.lock:
            proc.state.t_offset_s += resumed_at - paused_at
        proc.set_phase(Phase.TRACKING)
        proc.emit("resumed", f"resumed at t = {proc.state.t_ref:.2f} s")

    def track(self, duration: float) -> float:
        """The NMPC loop; returns the reference time reached."""
        proc, state = self.proc, self.proc.state
        link = proc.link()
        ref = proc.mission.reference
        delta_ms = proc.delta * 1000.0
        tol_ms = delta_ms / 4.0  # telemetry comes at >= 2/delta: accept a sample this early
        st = link.telemetry()
        tick_ms = float(st.lpn_time_ms or 0)
        next_ms = tick_ms - tol_ms
        last_state_ms = tick_ms
        proc.set_phase(Phase.TRACKING)
        t_ref = 0.0
        while True:
            try:
                proc.check()
            except Interrupted as it:
                if it.kind != Interrupt.PAUSE:
                    raise
                self.pause()
                st = link.telemetry()
                tick_ms = last_state_ms = float(st.lpn_time_ms or 0)
                next_ms = tick_ms - tol_ms
                continue
            st_new = proc.wait_state(next_ms)
            if st_new is None:
                cur = link.telemetry()
                if telemetry_lost(
                    last_state_ms=last_state_ms,
                    vehicle_ms=cur.vehicle_time_ms,
                    last_rx_wall=cur.vehicle_time_wall,
                    now_wall=time.monotonic(),
                    telemetry_timeout_s=proc.limits.telemetry_timeout_s,
                ):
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
                continue
            st = st_new
            if not proc.in_external(st):
                reason = (
                    f"vehicle left {proc.autopilot.external_name} (now {st.mode_name}): its "
                    "failsafe or a pilot took over; mission stopped"
                )
                state.set_reason(reason)
                proc.emit("left_offboard", reason, "critical")
                proc.safety.record_external(
                    "left_offboard", "critical", reason, (st.lpn_time_ms or 0) / 1000.0
                )
                raise Interrupted(Interrupt.LEFT_OFFBOARD)
            t_state_ms = float(st.lpn_time_ms)
            last_state_ms = t_state_ms
            tick = next_tick(tick_ms, t_state_ms, delta_ms, tol_ms, first=state.steps == 0)
            if tick.missed:
                with state.lock:
                    state.missed_periods += tick.missed
            tick_ms, next_ms = tick.tick_ms, tick.next_ms
            t_ref = t_state_ms / 1000.0 - state.t_offset_s
            if t_ref >= duration:
                break
            self._step(st, t_state_ms, t_ref, ref, delta_ms)
        return t_ref

    def _step(
        self,
        st: TelemetryState,
        t_state_ms: float,
        t_ref: float,
        ref: Reference,
        delta_ms: float,
    ) -> None:
        """One control period: solve, gate, send, log."""
        proc, state = self.proc, self.proc.state
        link = proc.link()
        x = st.state_enu()
        r = ref.sample(t_ref)
        t_solve0 = time.monotonic()
        try:
            rec = self.controller.step(x, t_ref, ref)
            u_nmpc = np.asarray(rec.u, dtype=float)
            h = np.asarray(rec.h, dtype=float)
            h_sat = saturate(h, proc.u_max)  # rec.h_saturated is a flag
            fb, fb_reason = bool(rec.fallback), str(rec.fallback_reason or "")
            solve_ms, status = float(rec.solve_ms), str(rec.status)
            iters, V, margin = int(rec.iterations), float(rec.V), float(rec.margin)
        except Exception as exc:  # controller crash: certified fallback, flagged
            rec = None
            h = auxiliary_law(x, r, proc.model, proc.gains)
            h_sat = saturate(h, proc.u_max)
            u_nmpc, fb, fb_reason = h_sat, True, f"controller error: {exc}"
            solve_ms, status, iters = (time.monotonic() - t_solve0) * 1000.0, "error", 0
            V, margin = lyapunov_value(x, r, proc.gains), 0.0
        # deadline: this loop's own latency (state received -> setpoint ready), in vehicle
        # time, must stay within one period; transport latency is not the loop's fault
        late_ms = (time.monotonic() - (st.lpn_wall or time.monotonic())) * 1000.0 * proc.time_scale
        deadline_missed = late_ms > delta_ms
        u_out, st_send, x_send = u_nmpc, st, x
        if deadline_missed:
            st_send = link.telemetry()
            x_send = st_send.state_enu()
            t_send_ref = (st_send.lpn_time_ms or t_state_ms) / 1000.0 - state.t_offset_s
            u_out = proc.fallback_u(x_send, t_send_ref)
        dec, age_v, age_w = proc.send_gated(
            u_out,
            st_send,
            x_send,
            r.eta,
            t_state_ms / 1000.0,
            h_saturated=h_sat,
            controller_fallback=fb,
            fallback_reason=fb_reason,
            deadline_missed=deadline_missed,
        )
        with state.lock:
            state.steps += 1
            state.t_ref = t_ref
            state.last_step = rec
            if math.isfinite(solve_ms):
                state.solve_ms.append(solve_ms)
            steps = state.steps
        proc.record.log_step(
            StepRow(
                step=steps,
                t_vehicle_s=t_state_ms / 1000.0,
                t_ref_s=t_ref,
                phase="track",
                x=x,
                ref_eta=r.eta,
                ref_eta_dot=r.eta_dot,
                u_sent=dec.u,
                u_nmpc=u_nmpc,
                h=h,
                V=V,
                margin=margin,
                solve_ms=solve_ms,
                iterations=iters,
                status=status,
                fallback=fb or deadline_missed,
                fallback_reason=("missed deadline" if deadline_missed else fb_reason),
                deadline_missed=deadline_missed,
                safety_action=dec.action,
                age_vehicle_s=age_v,
                age_wall_s=age_w,
            )
        )
        if dec.action != "continue":
            raise Interrupted(Interrupt.for_limit(dec.action))
