"""How the session carries out an interrupt taken inside a job, and the abort job.

An interrupt (:class:`gcs.engine.types.Interrupt`) is posted by an operator command (pause,
land, abort, close: :class:`gcs.engine.session.FlightSession`) or raised by the engine (a
safety limit, telemetry lost, the vehicle left external control); a running job takes it at
its next check, within one control period, as :class:`~gcs.engine.types.Interrupted`.
:meth:`InterruptHandler.guarded` wraps a job so that the interrupt is carried out on the
control thread, before the job returns:

- CLOSE: the setpoint stream stops (for an autopilot without a stream-loss failsafe the
  station commands its Hold); :attr:`Outcome.CLOSED`.
- operator ABORT / LAND: the job only stops (reason "operator abort" / "operator land"); the
  urgent job their command queued runs next and acts (:meth:`InterruptHandler.abort` for an
  abort: Hold, then the clear landing).
- PAUSE: Hold, confirmed; :attr:`Outcome.PAUSED` (the mission loop itself takes the pause and
  resumes: this is a pause outside it).
- LIMIT_HOLD: Hold. LIMIT_LAND: Hold (landing anyway if not confirmed), then the clear
  landing. LEFT_OFFBOARD: phase HOLD (the vehicle already left). TELEMETRY_LOST: the mission's
  ``abort_action`` (land straight down, no state to steer by, or Hold) if the vehicle still
  answers, else its own failsafe is in charge. Each of these is an abort: the measured flight
  enters phase ``abort`` and the outcome is :attr:`Outcome.ABORTED`.

A safety trip's message becomes the flight's reason (the first reason given is kept).
Landings never descend into an obstacle (:meth:`gcs.engine.paths.PathFlier.land_clear`).
Runs only on the session's control thread.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from gcs.engine.actor import job_name
from gcs.engine.measure import PhaseTimeline
from gcs.engine.paths import PathFlier
from gcs.engine.procedures import EmitFn, Procedures
from gcs.engine.state import FlightState
from gcs.engine.types import (
    Interrupt,
    Interrupted,
    JobInterrupted,
    Outcome,
    Phase,
    Result,
    SessionError,
)
from gcs.mission import AbortAction
from gcs.safety import Limits, SafetyMonitor


def stale_interrupts(urgent: bool) -> tuple[Interrupt, ...]:
    """Interrupts aimed at an earlier job that a new job must not take: PAUSE and RESUME
    always; ABORT and LAND too for an urgent job (it is the one that serves them)."""
    if urgent:
        return (Interrupt.PAUSE, Interrupt.RESUME, Interrupt.ABORT, Interrupt.LAND)
    return (Interrupt.PAUSE, Interrupt.RESUME)


class InterruptHandler:
    """Carries out interrupts for one session (see the module docstring).

    ``vehicle_time_s`` returns the vehicle's clock (s; None before any telemetry), the time
    the ``abort`` phase is entered at on ``timeline``."""

    def __init__(
        self,
        proc: Procedures,
        state: FlightState,
        safety: SafetyMonitor,
        limits: Limits,
        paths: PathFlier,
        timeline: PhaseTimeline,
        emit: EmitFn,
        vehicle_time_s: Callable[[], float | None],
    ) -> None:
        self.proc = proc
        self.state = state
        self.safety = safety
        self.limits = limits
        self.paths = paths
        self.timeline = timeline
        self.emit = emit
        self.vehicle_time_s = vehicle_time_s

    def guarded(self, fn: Callable[[], Any], raise_after: bool = True) -> Callable[[], Any]:
        """``fn`` as a job whose interrupt is carried out here (:meth:`handle`). Then, with
        ``raise_after``, a :class:`JobInterrupted` (a SessionError) tells the caller the
        command did not complete;
        otherwise the :class:`Outcome` is returned. The job keeps ``fn``'s name."""

        def run() -> Any:
            try:
                return fn()
            except Interrupted as it:
                outcome = self.handle(it.kind)
                if raise_after:
                    raise JobInterrupted(
                        f"{job_name(fn)} interrupted: {self.state.reason or it.kind} ({outcome})",
                        it.kind,
                    ) from None
                return outcome

        run.__name__ = getattr(fn, "__name__", "command")
        return run

    def enter_abort(self) -> None:
        """The measured flight enters (sticky) phase ``abort``."""
        self.timeline.enter("abort", self.vehicle_time_s())

    def abort(self) -> None:
        """The abort job: Hold at once (2 s of vehicle time to confirm; landing anyway if not
        confirmed), then the clear landing from where the vehicle is: never a descent into an
        obstacle; with no clear way down it holds and says so (SessionError). The flight's
        result is "aborted" whatever happens."""
        self.enter_abort()
        try:
            self.proc.hold_mode(timeout_vehicle_s=2.0)
        except SessionError as exc:
            self.emit("abort", f"Hold not confirmed ({exc}); landing anyway", "warning")
        try:
            self.paths.land_clear()
        finally:
            with self.state.lock:
                self.state.result = Result.ABORTED

    def handle(self, kind: Interrupt) -> Outcome:
        """Carry out ``kind``, taken inside a job; returns the job's outcome."""
        proc, state = self.proc, self.state
        trip = self.safety.tripped
        if trip is not None:
            state.set_reason(trip.message)
        if kind == Interrupt.CLOSE:
            self.emit("closed", "session closed: setpoint stream stopped", "warning")
            proc.stream_stopped("session closed")  # no-op where the vehicle's failsafe acts
            return Outcome.CLOSED
        if kind == Interrupt.ABORT:
            state.set_reason("operator abort")
            return Outcome.ABORTED
        if kind == Interrupt.LAND:
            state.set_reason("operator land")
            return Outcome.ABORTED
        if kind != Interrupt.PAUSE:  # from here on every remaining case is an abort
            self.enter_abort()
        if kind == Interrupt.LIMIT_LAND:
            try:
                proc.hold()
            except SessionError as exc:
                self.emit("abort", f"Hold not confirmed ({exc}); landing anyway", "warning")
            self.paths.land_clear()
            return Outcome.ABORTED
        if kind in (Interrupt.PAUSE, Interrupt.LIMIT_HOLD):
            proc.hold()
            return Outcome.PAUSED if kind == Interrupt.PAUSE else Outcome.ABORTED
        if kind == Interrupt.LEFT_OFFBOARD:
            proc.set_phase(Phase.HOLD)
            return Outcome.ABORTED
        return self._telemetry_lost()

    def _telemetry_lost(self) -> Outcome:
        """TELEMETRY_LOST: who stops the vehicle depends on the autopilot (PX4 leaves
        OFFBOARD by itself; ArduPilot GUIDED does not, the station's watchdog commands its
        Hold); the station then commands the mission's ``abort_action`` if it still can."""
        ap = self.proc.autopilot
        self.state.set_reason(
            "telemetry lost: the vehicle's failsafe took over"
            if ap.vehicle_stream_failsafe
            else f"telemetry lost: stream stalled in {ap.external_name}; the station commanded "
            f"{ap.hold_name}"
        )
        try:
            if self.proc.vehicle_landing():  # its own failsafe lands it: left alone
                self.proc.land()
            elif self.limits.abort_action == AbortAction.LAND:
                self.paths.land_clear(fly=False)  # no state to steer a route by
            else:
                self.proc.hold()
        except SessionError as exc:
            self.emit(
                "failsafe",
                f"cannot command the vehicle ({exc}); its own failsafe is in charge",
                "critical",
            )
        return Outcome.ABORTED
