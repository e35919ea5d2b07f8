"""FlightSession / run_mission over a fake vehicle link (tests/gcs/fake_link.py): operator
commands, interrupts, job outcomes and vehicle-time waits, with no sockets."""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from fake_link import MODE_HOLD, MODE_LAND, FakeLink

from controller.lyapunov import auxiliary_law, lyapunov_value, saturate
from gcs.engine import FlightSession, Outcome, Phase, Result, SessionError, run_mission
from gcs.mission import Mission, load_mission

ROOT = Path(__file__).resolve().parents[2]
SPEED = 10.0


class LawController:
    """The certified law h(x), saturated (fast; the NMPC is not under test here)."""

    def __init__(self, mission: Mission, block: threading.Event | None = None) -> None:
        self.model = mission.vehicle.model
        self.gains = mission.controller.gains
        self.block = block

    def step(self, x: np.ndarray, t: float, reference: Any) -> SimpleNamespace:
        if self.block is not None:
            self.block.wait(60.0)
        r = reference.sample(t)
        h = auxiliary_law(x, r, self.model, self.gains)
        return SimpleNamespace(
            u=saturate(h, np.asarray(self.model.u_max)),
            h=h,
            fallback=False,
            fallback_reason="",
            solve_ms=0.1,
            status="law",
            iterations=0,
            V=lyapunov_value(x, r, self.gains),
            margin=0.0,
        )


@pytest.fixture()
def hover() -> Mission:
    return load_mission(ROOT / "missions" / "hover.toml")


def session(mission: Mission, tmp_path: Path, **kw: Any) -> FlightSession:
    kw.setdefault("controller_factory", LawController)
    return FlightSession(
        mission, "fake:", tmp_path / "run", time_scale=SPEED, link_factory=FakeLink, **kw
    )


def wait_until(pred: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def kinds(s: FlightSession) -> list[tuple[str, str]]:
    out = []
    while not s.events.empty():
        ev = s.events.get_nowait()
        out.append((ev.kind, ev.message))
    return out


def airborne(s: FlightSession) -> FakeLink:
    s.connect()
    assert s.preflight().ok
    s.arm()
    s.takeoff()
    assert FakeLink.last is not None
    return FakeLink.last


def test_headless_run_flies_the_mission_through_the_public_api(hover, tmp_path):
    res = run_mission(
        hover,
        "fake:",
        tmp_path / "run",
        time_scale=SPEED,
        controller_factory=LawController,
        link_factory=FakeLink,
    )
    assert res.result == Result.COMPLETED and res.result == "completed", res.reason
    assert res.within_limits and res.exit_code == 0
    assert res.summary["ended_landed_disarmed"] is True
    # tracked for the planned 10 s of reference time, one step per period (50 ms)
    assert res.summary["duration_s"] == pytest.approx(hover.plan.track_duration_s, abs=0.1)
    assert res.summary["steps"] >= 0.9 * hover.plan.track_duration_s / hover.controller.delta


def test_pause_on_an_idle_session_reports_a_failed_hold(hover, tmp_path):
    s = session(hover, tmp_path)
    try:
        s.connect()
        FakeLink.last.refuse_modes.add(MODE_HOLD)
        fut = s.pause()
        assert isinstance(fut, Future)
        with pytest.raises(SessionError, match="AUTO.LOITER"):
            fut.result(timeout=10)
        evs = kinds(s)
        assert any(k == "command_failed" and "not confirmed" in m for k, m in evs), evs
    finally:
        s.close()
    log = (tmp_path / "run" / "events.jsonl").read_text()
    assert '"command_failed"' in log and "AUTO.LOITER (Hold) not confirmed" in log


def test_a_take_off_the_operator_lands_is_reported_interrupted_not_failed(hover, tmp_path):
    """Land during the climb: the take-off's caller hears JobInterrupted (a SessionError), and
    the record says command_interrupted (info, the interrupt named), never command_failed."""
    from gcs.engine import JobInterrupted

    s = session(hover, tmp_path)
    errors: list[BaseException] = []
    try:
        s.connect()
        assert s.preflight().ok
        s.arm()

        def climb() -> None:
            try:
                s.takeoff()
            except BaseException as exc:  # noqa: BLE001 - inspected below
                errors.append(exc)

        t = threading.Thread(target=climb)
        t.start()
        wait_until(lambda: (s.snapshot().position_enu or [0, 0, 0])[2] > 0.2, 30, "climbing")
        s.land()
        t.join(30)
        assert not t.is_alive()
        assert len(errors) == 1 and isinstance(errors[0], JobInterrupted), errors
        assert errors[0].by_operator and isinstance(errors[0], SessionError)
        assert str(errors[0]).startswith("takeoff interrupted: ")
        evs = kinds(s)
        assert any(k == "command_interrupted" and m == str(errors[0]) for k, m in evs), evs
        assert not any(k == "command_failed" for k, _ in evs), evs
    finally:
        s.close()
    log = (tmp_path / "run" / "events.jsonl").read_text()
    assert '"command_interrupted"' in log and '"interrupt": "land"' in log
    assert '"command_failed"' not in log


def test_abort_on_an_idle_session_reports_a_failed_landing(hover, tmp_path):
    s = session(hover, tmp_path)
    try:
        airborne(s)
        FakeLink.last.refuse_modes.update({MODE_HOLD, MODE_LAND})
        fut = s.abort()
        with pytest.raises(SessionError, match="AUTO.LAND"):
            fut.result(timeout=10)
        evs = kinds(s)
        assert any(k == "command_failed" and "AUTO.LAND" in m for k, m in evs), evs
    finally:
        s.close()


def test_land_interrupts_the_mission_and_goes_ahead_of_queued_jobs(hover, tmp_path):
    s = session(hover, tmp_path)
    ran: list[str] = []
    try:
        airborne(s)
        outcome: dict[str, Any] = {}
        th = threading.Thread(target=lambda: outcome.setdefault("r", s.start_mission()))
        th.start()
        wait_until(lambda: s.snapshot().phase == Phase.TRACKING, 20, "tracking")
        queued = s.submit(lambda: ran.append("queued job"))
        t0 = time.monotonic()
        s.land()  # waits until landed and disarmed
        assert time.monotonic() - t0 < 10.0
        th.join(10)
        assert outcome["r"] == Outcome.ABORTED
        snap = s.snapshot()
        assert snap.phase == Phase.LANDED and not snap.armed and snap.landed_state == "ON_GROUND"
        assert snap.reason == "operator land"
        with pytest.raises(SessionError, match="cancelled"):
            queued.result(timeout=1)
        assert ran == []  # the queued job never ran, before or after the landing
        # tracking stopped well before its planned end
        assert snap.elapsed_s < hover.plan.track_duration_s
    finally:
        s.close()


def test_a_long_pause_does_not_time_out_start_mission(hover, tmp_path):
    # the wait is bounded by progress: a pause 3x longer than the stall bound is fine
    s = session(hover, tmp_path, stall_timeout_s=1.0)
    try:
        airborne(s)
        outcome: dict[str, Any] = {}
        th = threading.Thread(
            target=lambda: outcome.setdefault("r", _catch(s.start_mission)), daemon=True
        )
        th.start()
        wait_until(lambda: s.snapshot().elapsed_s > 2.0, 20, "tracking to t = 2 s")
        s.pause()
        wait_until(lambda: s.snapshot().phase == Phase.PAUSED, 10, "paused")
        time.sleep(3.0)
        assert th.is_alive() and "r" not in outcome
        s.resume()
        th.join(30)
        assert outcome["r"] == Outcome.COMPLETED
    finally:
        s.close()


def test_a_stuck_control_thread_times_start_mission_out(hover, tmp_path):
    block = threading.Event()
    s = session(hover, tmp_path, stall_timeout_s=1.0, controller_factory=None)
    s.controller = LawController(hover, block)  # every step blocks: no progress at all
    try:
        airborne(s)
        t0 = time.monotonic()
        with pytest.raises(SessionError, match="no progress"):
            s.start_mission()
        assert time.monotonic() - t0 < 15.0
    finally:
        block.set()
        s.close()


def test_a_frozen_vehicle_clock_does_not_fail_the_flight(hover, tmp_path):
    """The vehicle's world stops for 0.5 s of wall time (5 s of vehicle time at --speed 10):
    its clock stopped too, so nothing is stale and the mission completes."""
    s = session(hover, tmp_path)
    try:
        link = airborne(s)
        outcome: dict[str, Any] = {}
        th = threading.Thread(target=lambda: outcome.setdefault("r", s.start_mission()))
        th.start()
        wait_until(lambda: s.snapshot().elapsed_s > 3.0, 20, "tracking to t = 3 s")
        link.freeze(0.5)
        th.join(30)
        assert outcome["r"] == Outcome.COMPLETED
        counts = s.snapshot().safety_counts
        assert "stale_telemetry" not in counts and "left_offboard" not in counts, counts
    finally:
        s.close()


def test_a_dead_link_stops_the_stream_and_the_flight(hover, tmp_path):
    """No telemetry for 3 s of wall time (> the 1 s dead-link bound): tracking stops."""
    s = session(hover, tmp_path)
    try:
        link = airborne(s)
        outcome: dict[str, Any] = {}
        th = threading.Thread(target=lambda: outcome.setdefault("r", s.start_mission()))
        th.start()
        wait_until(lambda: s.snapshot().elapsed_s > 3.0, 20, "tracking to t = 3 s")
        sent = link.sent_setpoints
        link.freeze(3.0)
        time.sleep(2.5)
        assert link.sent_setpoints - sent <= 2  # at most what was in flight at the freeze
        th.join(30)
        assert outcome["r"] == Outcome.ABORTED
        assert "telemetry lost" in s.snapshot().reason
    finally:
        s.close()


def _catch(fn: Any) -> Any:
    try:
        return fn()
    except Exception as exc:  # noqa: BLE001 - the test inspects it
        return exc


def test_headless_operator_abort_lands_once_and_reports_it(hover, tmp_path):
    """What Ctrl-C in `gcs run --headless` does: abort() mid-mission. The run ends aborted
    for the operator's reason, landed and disarmed, and no command failed on the way."""
    holder: dict[str, Any] = {}
    th = threading.Thread(
        target=lambda: holder.setdefault(
            "res",
            run_mission(
                hover,
                "fake:",
                tmp_path / "run",
                time_scale=SPEED,
                controller_factory=LawController,
                link_factory=FakeLink,
                on_session=lambda s: holder.setdefault("s", s),
            ),
        )
    )
    th.start()
    wait_until(lambda: "s" in holder and holder["s"].snapshot().elapsed_s > 2.0, 30, "tracking")
    holder["s"].abort()
    th.join(60)
    res = holder["res"]
    assert res.result == Result.ABORTED and res.reason == "operator abort"
    assert res.summary["ended_landed_disarmed"] is True
    events = dict(res.summary["safety_events"])
    # a loaded machine may make a wall-clock step late: its fallback is reported as one
    late = events.pop("fallback", 0)
    assert events == {"operator_abort": 1}
    assert late <= res.summary["missed_deadlines"] + res.summary["missed_periods"], res.summary
    log = (tmp_path / "run" / "events.jsonl").read_text()
    assert '"command_failed"' not in log


def _with_plan(mission: Mission, tmp_path: Path, extra: str) -> Mission:
    """``mission`` with lines added to its [plan] section (written next to the run)."""
    text = mission.text.replace("[plan]\n", "[plan]\n" + extra + "\n", 1)
    assert text != mission.text
    path = tmp_path / f"{mission.name}_plan.toml"
    path.write_text(text)
    return load_mission(path)


def test_landing_at_land_at_flies_there_then_descends(hover, tmp_path):
    """[plan] land_at: after the hold the vehicle flies (route reference, the mission's
    controller) to above land_at and lands there, not below the hold point."""
    m = _with_plan(hover, tmp_path, "land_at = [-1.5, 2.0]")
    res = run_mission(
        m, "fake:", tmp_path / "run", time_scale=SPEED, controller_factory=LawController,
        link_factory=FakeLink,
    )
    assert res.result == Result.COMPLETED, res.reason
    x = FakeLink.last._x  # the fake vehicle's own state
    assert np.hypot(x[0] + 1.5, x[1] - 2.0) < 0.15 and x[2] == 0.0
    hold = m.reference.sample(m.plan.track_duration_s).eta[0:3]
    assert np.hypot(x[0] - hold[0], x[1] - hold[1]) > 1.0
    rows = (tmp_path / "run" / "control.csv").read_text().splitlines()
    assert any(",landing," in r for r in rows)  # the route's control steps
    assert res.summary["steps"] < len(rows) - 1  # ... not counted as tracking steps
    assert res.summary["phase_timeline"][-1]["phase"] == "end"


def test_no_clear_landing_holds_and_says_so(hover, tmp_path, monkeypatch):
    """When no clear way down exists the station holds (never descends) and says so: event,
    summary key, the run aborted with the reason; the vehicle is still airborne in Hold."""
    import gcs.engine.paths

    monkeypatch.setattr(gcs.engine.paths, "landing_route", lambda mission, p: None)
    res = run_mission(
        hover, "fake:", tmp_path / "run", time_scale=SPEED, controller_factory=LawController,
        link_factory=FakeLink,
    )
    fake = FakeLink.last
    assert res.result == Result.ABORTED
    assert "no clear landing route" in res.reason
    assert res.summary["no_clear_landing"].startswith("no clear landing route from (")
    assert res.summary["ended_landed_disarmed"] is False
    assert fake._armed and fake._x[2] > 0.5 and fake._mode == MODE_HOLD
    assert MODE_LAND not in fake.mode_requests
    log = (tmp_path / "run" / "events.jsonl").read_text()
    assert '"no_clear_landing"' in log
