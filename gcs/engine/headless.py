"""The headless driver: :func:`run_mission` flies a mission end to end through the public
API of :class:`gcs.engine.session.FlightSession` (what ``gcs run --headless`` runs)."""

from __future__ import annotations

import contextlib
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from controller.simulate import Controller
from gcs.engine.session import FlightSession, LinkFactory
from gcs.engine.types import (
    LinkStatus,
    Outcome,
    PreflightReport,
    Result,
    RunResult,
    SessionError,
    SessionEvent,
)
from gcs.link import LinkError, LockstepMismatch
from gcs.mission import Mission
from gcs.plan import PlanReport

#: Wall seconds to wait for an abort landing's job (it is itself bounded by vehicle time).
ABORT_WAIT_S = 600.0


def can_command(session: FlightSession) -> bool:
    """The vehicle is armed and the link connected: a command (land, abort) can get through."""
    snap = session.snapshot()
    return snap.armed and snap.link_status == LinkStatus.CONNECTED


@dataclass
class Start:
    """How far :func:`start_flight` got: the preflight report (None before it ran) and
    whether the vehicle may be airborne (armed: from then on a failure must land it)."""

    preflight: PreflightReport | None = None
    airborne: bool = False


def start_flight(session: FlightSession, start: Start) -> None:
    """The start of every headless flight: connect, preflight, arm, take off (to the
    mission's take-off altitude, holding). Raises :class:`SessionError` ("preflight failed:
    ...") when the preflight fails, before arming; ``start`` records the progress."""
    session.connect()
    start.preflight = session.preflight()
    if not start.preflight.ok:
        raise SessionError("preflight failed: " + start.preflight.failures())
    session.arm()
    start.airborne = True
    session.takeoff()


def finish_flight(session: FlightSession, result: Result, reason: str, start: Start,
                  **extra: object) -> RunResult:
    """The end of every headless flight: write summary.json (``extra``: more top-level keys),
    note the result, close the session; the :class:`RunResult` (completed only if within the
    limits too)."""
    summary, within, reason = session.write_summary(result, reason, start.preflight, **extra)
    ok = result == Result.COMPLETED and within
    session.note("result", f"{result}: {reason}", "info" if ok else "critical")
    session.close()
    record_ok = session.record.complete and session.record.summary_written
    return RunResult(result, reason, session.run_dir, summary, start.preflight, within,
                     record_ok)


def fail_flight(
    session: FlightSession, exc: Exception, reason: str, airborne: bool, what: str
) -> tuple[Result, str]:
    """The failure tail of a headless flight (``gcs run --headless``, ``gcs identify --fly``):
    record why and get the vehicle down; returns (result, reason) for the summary.

    A :class:`SessionError` or :class:`LinkError` (a command failed, the link died): the
    reason is ``reason`` if one was set, else the exception's text; noted as "<what> failed";
    the result is ABORTED if the vehicle was airborne, else FAILED; airborne and still
    commandable (armed, link connected): abort (Hold, then land), waited for up to
    :data:`ABORT_WAIT_S`. Anything else is an internal error: FAILED, noted with its
    traceback; airborne and armed: the same abort. A failed abort is appended to the reason."""
    if isinstance(exc, SessionError | LinkError):
        reason = reason or str(exc)
        result = Result.ABORTED if airborne else Result.FAILED
        session.note("failed", f"{what} failed: {exc}", "critical")
        abort = airborne and can_command(session)
        abort_reason = str(exc)
    else:
        result, reason = Result.FAILED, f"internal error: {exc!r}"
        trace = "".join(traceback.format_exception(exc))
        session.note("failed", reason + "\n" + trace, "critical")
        abort = airborne and session.snapshot().armed
        abort_reason = reason
    if abort:
        try:
            session.abort(reason=abort_reason).result(timeout=ABORT_WAIT_S)
        except Exception as exc2:
            reason += f"; abort landing failed: {exc2}"
    return result, reason


def run_mission(
    mission: Mission,
    connect_url: str,
    out_dir: str | Path | None = None,
    *,
    signing_key: bytes | None = None,
    time_scale: float = 1.0,
    on_event: Callable[[SessionEvent], None] | None = None,
    on_session: Callable[[FlightSession], None] | None = None,
    connect_timeout_s: float = 15.0,
    controller_factory: Callable[[Mission], Controller] | None = None,
    link_factory: LinkFactory | None = None,
    restore_params: bool = True,
    strict: bool = False,
    plan: PlanReport | None = None,
    lockstep: bool = False,
) -> RunResult:
    """Fly ``mission`` end to end, headless: connect, preflight, arm, take off, track, hold,
    land, wait landed+disarmed; writes the run directory and returns the result.

    After an abort (a limit, the vehicle leaving OFFBOARD) the vehicle holds for
    ``plan.hold_s`` (vehicle time), then lands: nobody is there to decide. After a failed
    command while airborne: abort (Hold, then land). ``on_session`` receives the session
    right after it is created (progress displays poll its :meth:`FlightSession.snapshot`).
    ``restore_params``: set the parameters the autopilot's preflight changed (ArduPilot's
    GUID_TIMEOUT) back before the summary is written (False: leave them).
    ``plan``: the whole-flight plan (``gcs.plan.plan_report``; computed in preflight if None);
    a refused plan (``strict``: any warning too) fails the preflight, before arming.
    ``lockstep``: fly on lockstep grants (the vehicle must advertise it: sitl-mock
    --lockstep); the flight is then a function of the mission, the options and the seed."""
    session = FlightSession(
        mission,
        connect_url,
        out_dir,
        signing_key=signing_key,
        time_scale=time_scale,
        on_event=on_event,
        connect_timeout_s=connect_timeout_s,
        controller_factory=controller_factory,
        link_factory=link_factory,
        restore_params=restore_params,
        strict=strict,
        plan=plan,
        lockstep=lockstep,
    )
    if on_session is not None:
        on_session(session)
    result, reason = Result.FAILED, ""
    start = Start()
    try:
        start_flight(session, start)
        outcome = session.start_mission()
        if outcome == Outcome.COMPLETED:
            if mission.plan.land:
                session.land()
            result, reason = Result.COMPLETED, "mission flown"
        else:
            snap = session.snapshot()
            result = Result.ABORTED
            reason = snap.reason or snap.tripped or f"mission ended: {outcome}"
            if session.abort_job is not None:  # an abort is landing it: wait for that
                try:
                    session.abort_job.result(timeout=ABORT_WAIT_S)
                except Exception as exc2:
                    reason += f"; abort landing failed: {exc2}"
            elif can_command(session):
                session.note("headless_land", "headless run: landing after the abort hold")
                session.land(after_s=mission.plan.hold_s)
    except LockstepMismatch:  # found at connect: nothing armed; the caller says so (exit 2)
        session.close()
        raise
    except Exception as exc:  # a failed command, a dead link or an internal error
        result, reason = fail_flight(session, exc, reason, start.airborne, "run")
    with contextlib.suppress(Exception):  # a dead link must not lose the summary
        session.restore_params()
    return finish_flight(session, result, reason, start)
