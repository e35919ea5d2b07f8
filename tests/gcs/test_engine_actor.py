"""The engine's rooms around the session, each on its own: the control thread
(:class:`gcs.engine.actor.ControlThread`), interrupt handling (:mod:`gcs.engine.interrupts`)
and the changed-parameter restore (:mod:`gcs.engine.params`). No sockets, no session.

The fakes record what the room asked of the vehicle; the checks are the modules' contracts
(the order of jobs, which interrupt leads to which commands and outcome, one PARAM_SET per
changed parameter confirmed by its value)."""

from __future__ import annotations

import pickle
import threading
import time
from types import SimpleNamespace
from typing import Any

import pytest

from gcs.engine.actor import ControlThread
from gcs.engine.interrupts import InterruptHandler, stale_interrupts
from gcs.engine.measure import PhaseTimeline
from gcs.engine.params import ChangedParams
from gcs.engine.state import FlightState
from gcs.engine.types import (
    Interrupt,
    Interrupted,
    JobInterrupted,
    Outcome,
    Phase,
    SessionError,
)


# ------------------------------------------------------------------ the control thread
class Recorder:
    def __init__(self) -> None:
        self.failed: list[tuple[str, str]] = []
        self.cancelled: list[tuple[str, str]] = []
        self.started: list[bool] = []
        self.beat = time.monotonic()

    def thread(self, stall_timeout_s: float = 60.0) -> ControlThread:
        return ControlThread(
            on_start=self.started.append,
            on_failure=lambda name, exc: self.failed.append((name, str(exc))),
            on_cancel=lambda name, why: self.cancelled.append((name, why)),
            last_beat_wall=lambda: self.beat,
            stall_timeout_s=stall_timeout_s,
        )


def test_jobs_run_in_order_on_one_thread_and_urgent_ones_cancel_the_queue() -> None:
    rec = Recorder()
    ct = rec.thread()
    gate = threading.Event()
    ran: list[tuple[str, str]] = []

    def job(name: str, wait: bool = False) -> Any:
        def fn() -> str:
            if wait:
                assert gate.wait(10.0)
            ran.append((name, threading.current_thread().name))
            return name

        fn.__name__ = name
        return fn

    try:
        first = ct.submit(job("first", wait=True))
        time.sleep(0.05)  # first is running, the next ones queue behind it
        queued = [ct.submit(job(f"q{i}")) for i in range(3)]
        land = ct.submit(job("land"), urgent=True)
        gate.set()
        assert first.result(5.0) == "first" and land.result(5.0) == "land"
        for fut in queued:
            with pytest.raises(SessionError, match="cancelled: land first"):
                fut.result(5.0)
        assert [name for name, _ in ran] == ["first", "land"]
        assert {thread for _, thread in ran} == {"gcs-control"}
        assert [name for name, _ in rec.cancelled] == ["q0", "q1", "q2"]
        assert rec.started == [False, True]  # urgency told to the session before each job
    finally:
        ct.stop("test over")


def test_a_failing_job_nobody_waits_for_is_still_reported() -> None:
    rec = Recorder()
    ct = rec.thread()

    def takeoff() -> None:
        raise SessionError("not armed: arm() first")

    try:
        fut = ct.submit(takeoff)
        deadline = time.monotonic() + 5.0
        while not rec.failed and time.monotonic() < deadline:
            time.sleep(0.01)
        assert rec.failed == [("takeoff", "not armed: arm() first")]
        assert isinstance(fut.exception(1.0), SessionError)
    finally:
        ct.stop("test over")


def test_a_wait_lasts_while_the_job_beats_and_ends_when_it_stops() -> None:
    rec = Recorder()
    ct = rec.thread(stall_timeout_s=0.4)
    stop_beating = threading.Event()

    def long_job() -> str:  # beats for ~1 s (> 2 stall timeouts), then hangs
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            rec.beat = time.monotonic()
            time.sleep(0.02)
        stop_beating.wait(10.0)
        return "done"

    try:
        t0 = time.monotonic()
        with pytest.raises(SessionError, match="long: no progress for 0 s"):
            ct.wait(ct.submit(long_job), "long")
        assert time.monotonic() - t0 >= 1.0 + 0.4  # not before the beats stopped
        stop_beating.set()
    finally:
        ct.stop("test over")


def test_a_stopped_thread_refuses_jobs() -> None:
    ct = Recorder().thread()
    ct.stop("closed")
    with pytest.raises(SessionError, match="session is closed"):
        ct.submit(lambda: None).result(1.0)


def test_a_call_gives_up_after_its_timeout() -> None:
    ct = Recorder().thread()
    release = threading.Event()

    def preflight() -> None:
        release.wait(10.0)

    try:
        with pytest.raises(SessionError, match="preflight timed out after 0.2 s"):
            ct.call(preflight, 0.2)
    finally:
        release.set()
        ct.stop("test over")


# ------------------------------------------------------------------ interrupts
class FakeProc:
    """What the handler may ask of the procedures; ``hold_fails``: Hold is not confirmed."""

    def __init__(self, hold_fails: bool = False, vehicle_failsafe: bool = True) -> None:
        self.calls: list[str] = []
        self.hold_fails = hold_fails
        self.autopilot = SimpleNamespace(
            vehicle_stream_failsafe=vehicle_failsafe,
            external_name="GUIDED",
            hold_name="BRAKE",
        )

    def hold(self) -> None:
        self.calls.append("hold")
        if self.hold_fails:
            raise SessionError("mode Hold not confirmed")

    def hold_mode(self, timeout_vehicle_s: float = 3.0) -> None:
        self.calls.append(f"hold_mode {timeout_vehicle_s:g}")
        if self.hold_fails:
            raise SessionError("mode Hold not confirmed")

    def set_phase(self, phase: Phase) -> None:
        self.calls.append(f"phase {phase.value}")

    def stream_stopped(self, why: str) -> bool:
        self.calls.append(f"stream_stopped {why}")
        return False

    def vehicle_landing(self) -> bool:
        """The vehicle is not in its land mode of its own (nothing to leave alone)."""
        return False


class FakePaths:
    def __init__(self, proc: FakeProc) -> None:
        self.proc = proc

    def land_clear(self, fly: bool = True) -> None:
        self.proc.calls.append(f"land_clear fly={fly}")


def handler(
    proc: FakeProc, abort_action: str = "land", trip: str | None = None
) -> tuple[InterruptHandler, FlightState, PhaseTimeline, list[tuple[str, str]]]:
    state = FlightState()
    timeline = PhaseTimeline()
    timeline.enter("takeoff", 1.0)  # airborne: phases are measured
    events: list[tuple[str, str]] = []
    safety = SimpleNamespace(tripped=None if trip is None else SimpleNamespace(message=trip))
    h = InterruptHandler(
        proc,  # type: ignore[arg-type]
        state,
        safety,  # type: ignore[arg-type]
        SimpleNamespace(abort_action=abort_action),  # type: ignore[arg-type]
        FakePaths(proc),  # type: ignore[arg-type]
        timeline,
        lambda kind, message, severity="info", **_: events.append((kind, severity)),
        lambda: 5.0,
    )
    return h, state, timeline, events


@pytest.mark.parametrize(
    ("kind", "outcome", "calls", "abort_phase"),
    [
        (Interrupt.PAUSE, Outcome.PAUSED, ["hold"], False),
        (Interrupt.LIMIT_HOLD, Outcome.ABORTED, ["hold"], True),
        (Interrupt.LIMIT_LAND, Outcome.ABORTED, ["hold", "land_clear fly=True"], True),
        (Interrupt.LEFT_OFFBOARD, Outcome.ABORTED, ["phase hold"], True),
        (Interrupt.TELEMETRY_LOST, Outcome.ABORTED, ["land_clear fly=False"], True),
        (Interrupt.ABORT, Outcome.ABORTED, [], False),  # its urgent job acts, not the handler
        (Interrupt.LAND, Outcome.ABORTED, [], False),
        (Interrupt.CLOSE, Outcome.CLOSED, ["stream_stopped session closed"], False),
    ],
)
def test_each_interrupt_commands_what_its_contract_says(
    kind: Interrupt, outcome: Outcome, calls: list[str], abort_phase: bool
) -> None:
    proc = FakeProc()
    h, _state, timeline, _ = handler(proc)
    assert h.handle(kind) == outcome
    assert proc.calls == calls
    assert (timeline.current == "abort") == abort_phase


def test_a_limit_landing_lands_even_when_hold_is_not_confirmed() -> None:
    proc = FakeProc(hold_fails=True)
    h, _, _, events = handler(proc)
    assert h.handle(Interrupt.LIMIT_LAND) == Outcome.ABORTED
    assert proc.calls == ["hold", "land_clear fly=True"]
    assert ("abort", "warning") in events


def test_telemetry_lost_with_abort_action_hold_holds_and_says_who_acted() -> None:
    proc = FakeProc(hold_fails=True, vehicle_failsafe=False)
    h, state, _, events = handler(proc, abort_action="hold")
    assert h.handle(Interrupt.TELEMETRY_LOST) == Outcome.ABORTED
    assert proc.calls == ["hold"]
    assert state.reason == "telemetry lost: stream stalled in GUIDED; the station commanded BRAKE"
    assert ("failsafe", "critical") in events  # the Hold failed: the vehicle is on its own


def test_a_safety_trip_is_the_first_reason_kept() -> None:
    h, state, _, _ = handler(FakeProc(), trip="geofence: x 12.0 m > 10.0 m")
    h.handle(Interrupt.LIMIT_HOLD)
    h.handle(Interrupt.ABORT)
    assert state.reason == "geofence: x 12.0 m > 10.0 m"


def test_the_abort_job_holds_then_lands_and_marks_the_result() -> None:
    proc = FakeProc(hold_fails=True)
    h, state, timeline, events = handler(proc)
    h.abort()
    assert proc.calls == ["hold_mode 2", "land_clear fly=True"]
    assert state.result == "aborted" and timeline.current == "abort"
    assert ("abort", "warning") in events


def test_a_guarded_job_reports_its_interrupt() -> None:
    proc = FakeProc()
    h, _, _, _ = handler(proc)

    def takeoff() -> None:
        raise Interrupted(Interrupt.PAUSE)

    job = h.guarded(takeoff)
    assert job.__name__ == "takeoff"
    with pytest.raises(SessionError, match=r"^takeoff interrupted: pause \(paused\)$"):
        job()
    assert h.guarded(takeoff, raise_after=False)() == Outcome.PAUSED


@pytest.mark.parametrize(
    ("kind", "by_operator"),
    [(Interrupt.LAND, True), (Interrupt.ABORT, True), (Interrupt.LIMIT_LAND, False),
     (Interrupt.TELEMETRY_LOST, False)],
)
def test_an_interrupted_job_says_which_interrupt_and_whether_an_operator_posted_it(
    kind: Interrupt, by_operator: bool
) -> None:
    h, _, _, _ = handler(FakeProc())

    def takeoff() -> None:
        raise Interrupted(kind)

    with pytest.raises(JobInterrupted) as info:
        h.guarded(takeoff)()
    assert info.value.kind is kind and info.value.by_operator is by_operator
    copy = pickle.loads(pickle.dumps(info.value))  # it crosses the TUI's process boundary
    assert str(copy) == str(info.value) and copy.kind is kind


def test_stale_interrupts_an_urgent_job_serves_abort_and_land() -> None:
    assert set(stale_interrupts(False)) == {Interrupt.PAUSE, Interrupt.RESUME}
    assert set(stale_interrupts(True)) == {
        Interrupt.PAUSE, Interrupt.RESUME, Interrupt.ABORT, Interrupt.LAND
    }


# ------------------------------------------------------------------ changed parameters
class ParamLink:
    """PARAM_SET answered by the value the vehicle then reports (``answers``; absent: echo)."""

    def __init__(self, answers: dict[str, float | None] | None = None) -> None:
        self.sent: list[tuple[str, float]] = []
        self.answers = answers or {}

    def set_param(self, name: str, value: float, timeout_wall_s: float) -> float | None:
        self.sent.append((name, value))
        return self.answers.get(name, value)


def test_changed_parameters_are_set_back_once_and_confirmed_by_value() -> None:
    events: list[tuple[str, str]] = []
    params = ChangedParams(lambda k, m, sev="info", **_: events.append((m, sev)), 10.0)
    params.note({"GUID_TIMEOUT": 3.0})
    params.note({"GUID_TIMEOUT": 0.5, "WPNAV_SPEED": 500.0})  # the first old value is kept
    link = ParamLink({"WPNAV_SPEED": 480.0})
    params.set_back(link)  # type: ignore[arg-type]
    assert link.sent == [("GUID_TIMEOUT", 3.0), ("WPNAV_SPEED", 500.0)]
    assert params.restored == {"GUID_TIMEOUT": True, "WPNAV_SPEED": False}
    assert ("WPNAV_SPEED NOT restored to 500 (reports 480.0)", "warning") in events
    params.set_back(link)  # type: ignore[arg-type]
    assert len(link.sent) == 2  # each at most once


def test_parameters_left_as_set_when_asked() -> None:
    events: list[str] = []
    params = ChangedParams(lambda k, m, sev="info", **_: events.append(m), 1.0, restore=False)
    params.note({"GUID_TIMEOUT": 3.0})
    link = ParamLink()
    params.set_back(None)  # no link: nothing to do, nothing decided
    assert params.restored == {}
    params.set_back(link)  # type: ignore[arg-type]
    assert link.sent == [] and params.restored == {"GUID_TIMEOUT": False}
    assert events == ["GUID_TIMEOUT left as set (was 3): --keep-guid-timeout"]
