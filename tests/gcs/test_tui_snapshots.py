"""Snapshot tests of the main screens of ``gcs fly`` (pytest-textual-snapshot): the mission
picker (an invalid file's error, a valid mission's summary), the flight screen before connecting
and in flight, the preflight report, the arm confirmation, the quit dialog and the help screen.

Each screenshot is compared with the SVG committed under ``__snapshots__/`` next to this file;
a screen that changes fails its test. After a deliberate change, look at the new screens and
write them with ``pytest tests/gcs/test_tui_snapshots.py --snapshot-update`` (docs/tui.md).

Deterministic by construction: a fixed terminal size; the missions are written from this file
into a temporary directory that is the working directory, so every path on screen is relative
(``missions/...``); no child process, no vehicle and no clock: :class:`ScriptedSession` answers
every command at once and hands the app the states of a made-up flight (fixed vehicle times,
solve times and positions along the mission's reference) as the messages the real session
posts; the app's frame timer is slowed so that only the test draws frames.

Also the messages' rules, with the same scripted session: a queued view is superseded by a newer
one of its session, a closed session's messages are dropped, and the real adapter turns what
the child pushes into messages (events before the app listens are kept for it).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import pytest_textual_snapshot

from gcs.engine.types import LinkStatus, Phase, SessionSnapshot
from gcs.mission import Mission, load_mission
from gcs.tui.app import FlightScreen, GroundStationApp
from gcs.tui.messages import EventsArrived, SessionMessage, ViewUpdated
from gcs.tui.screens import MissionPickerScreen
from gcs.tui.session import PreflightInfo, SessionAdapter
from gcs.tui.view import FlightView, UiEvent

# pytest-textual-snapshot 1.0.0 names its extension for syrupy < 5 (``_file_extension``); syrupy
# 7 reads ``file_extension``, without which the SVGs would be stored as ``.raw`` files
pytest_textual_snapshot.SVGImageExtension.file_extension = "svg"

SIZE = (140, 42)
#: Frames per second of the app's own timer: one in 1000 s, so only the test draws.
NO_TIMER_HZ = 1e-3

CIRCLE = """\
# A 2 m circle at 1.5 m with an obstacle on the path (the paper's scenario).
name = "circle_obstacle"
description = "2 m circle at 1.5 m altitude, 20 s per lap; a 0.3 m sphere on the path."

[vehicle]
tau = [0.5, 0.5, 0.333, 0.2]
gain = [1.0, 1.0, 1.0, 1.0]
u_max = [1.0, 1.0, 1.0, 1.0]
takeoff_altitude = 1.5

[trajectory]
type = "circle"
center = [-2.0, 0.0, 1.5]
radius = 2.0
period = 20.0
yaw = { mode = "tangent" }

[[obstacles]]
name = "pole-top"
shape = "sphere"
center = [-2.0, 2.0, 1.5]
radius = 0.3
safety_radius = 0.8

[controller]
horizon = 20
delta = 0.05
solver = "fast"
stability_constraint = true

[plan]
laps = 1
hold_s = 1.0
land = true
"""

BROKEN = """\
name = "broken"
[trajectory]
type = "circle"
center = [0.0, 0.0, 1.5]
radius = 1.0
period = 10.0
[[obstacles]]
center = [1.0, 0.0, 1.5]
radius = 0.5
safety_radius = 0.2
"""

PREFLIGHT = PreflightInfo(
    True,
    "PASSED, Theorem 1 holds (+0.42)",
    [
        "PASS  link: heartbeat 0.1 s ago",
        "PASS  autopilot: PX4, OFFBOARD / AUTO.LOITER / AUTO.LAND",
        "PASS  position estimate valid",
        "PASS  battery 12.40 V",
        "PASS  Theorem 1 at the start state: margin +0.42",
    ],
    0.42,
)


class ScriptedSession:
    """A session that answers every command at once (no process, no vehicle) and posts the
    views the test gives it, as :class:`gcs.tui.session.SessionAdapter` posts the pushed
    snapshots: what the app needs of a :class:`gcs.tui.session.Session`."""

    url = "udpin:127.0.0.1:14540"
    owns_vehicle = True

    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        self._post: Callable[[SessionMessage], object] | None = None
        self._view = FlightView(link="connecting", url=self.url,
                                u_max=np.asarray(mission.vehicle.model.u_max, float))

    def listen(self, post: Callable[[SessionMessage], object]) -> None:
        self._post = post

    def push(self, view: FlightView, events: tuple[UiEvent, ...] = ()) -> None:
        """The flight process pushed ``view`` (and ``events``)."""
        assert self._post is not None, "the app listens once it has made the session"
        self._view = view
        if events:
            self._post(EventsArrived(self, events))
        self._post(ViewUpdated(self, view))

    def view(self) -> FlightView:
        return self._view

    def start(self) -> None:
        pass

    def preflight(self) -> PreflightInfo:
        return PREFLIGHT

    def start_mission(self) -> str:
        return "completed"

    def arm(self) -> None: ...
    def takeoff(self) -> None: ...
    def pause(self) -> None: ...
    def resume(self) -> None: ...
    def land(self) -> None: ...
    def abort(self) -> None: ...
    def hold_and_release(self) -> None: ...
    def land_and_release(self, wait_landed_s: float) -> None: ...
    def close(self) -> None: ...


def flying_view(mission: Mission, t: float, **changes: Any) -> FlightView:
    """The made-up state at mission time ``t`` (s): tracking, 5 cm outside the reference, the
    horizon on the reference ahead, fixed controller figures; vehicle time ``20 + t``."""
    ref = mission.reference
    eta = np.asarray(ref.sample(t).eta, float)
    centre = np.array([-2.0, 0.0])
    out = eta[:2] - centre
    pos = np.array([*(eta[:2] + 0.05 * out / np.linalg.norm(out)), eta[2] - 0.03])
    horizon = np.array([[*ref.sample(t + 0.05 * k).eta[:3], 0, 0, 0, 0, 0] for k in range(21)])
    duration = mission.plan.track_duration_s
    fields: dict[str, Any] = dict(
        link="connected", url=ScriptedSession.url, heartbeat_age_s=0.1, autopilot="PX4",
        modes="OFFBOARD, hold AUTO.LOITER, land AUTO.LAND", mode="OFFBOARD", armed=True,
        landed="IN_AIR", battery_v=12.4, battery_pct=87.0, position=pos,
        velocity=np.array([0.3, 0.6, 0.0]), yaw_deg=float(np.degrees(eta[3])),
        vehicle_time_s=20.0 + t, phase="tracking", progress=t / duration, elapsed_s=t,
        remaining_s=duration - t, reference_position=eta[:3],
        u=np.array([0.62, -0.18, 0.05, 0.31]), streaming=True,
        u_max=np.asarray(mission.vehicle.model.u_max, float), predicted=horizon,
        steps=int(t / 0.05), solve_ms_median=1.84, solve_ms_p99=3.12, iterations=2,
        fallbacks=0, lyapunov_v=0.0123, margin=0.0042, missed_periods=0,
        safety_counts={"stale_telemetry": 1},
    )
    fields.update(changes)
    return FlightView(**fields)


@pytest.fixture
def missions(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """``missions/`` (the circle and a broken file) in a temporary working directory."""
    monkeypatch.chdir(tmp_path)
    d = Path("missions")
    d.mkdir()
    (d / "circle_obstacle.toml").write_text(CIRCLE)
    (d / "a_broken.toml").write_text(BROKEN)
    return d


def make_app(missions: Path, mission: Path | None) -> GroundStationApp:
    return GroundStationApp(mission_path=mission, missions_dir=missions,
                            session_factory=ScriptedSession, poll_hz=NO_TIMER_HZ)


async def until(pilot: Any, cond: Callable[[], bool], what: str, tries: int = 200) -> None:
    """Let the app process its messages until ``cond()`` (at most ``tries`` rounds)."""
    for _ in range(tries):
        if cond():
            return
        await pilot.pause()
    raise AssertionError(f"never happened: {what}")


async def connect(pilot: Any) -> ScriptedSession:
    """Press c, close the preflight report; the app's session."""
    app = pilot.app
    await pilot.press("c")
    await until(pilot, lambda: app.preflight is not None, "preflight")
    await pilot.press("enter")
    await until(pilot, lambda: isinstance(app.screen, FlightScreen), "report closed")
    return app.session


async def fly(pilot: Any, until_t: float = 7.0) -> None:
    """Connect, then the made-up flight: take-off done, 0.5 s samples of tracking to
    ``until_t``, one frame drawn per sample (plots every other one)."""
    app = pilot.app
    session = await connect(pilot)
    mission = app.mission
    session.push(flying_view(mission, 0.0, phase="ready", mode="AUTO.LOITER", u=None,
                             streaming=False, predicted=None, steps=0, progress=0.0),
                 (UiEvent(19.0, "info", "mode", "AUTO.LOITER"),))
    await pilot.pause()
    session.push(flying_view(mission, 0.0), (UiEvent(20.0, "info", "mode", "OFFBOARD"),))
    for k in range(int(until_t / 0.5) + 1):
        session.push(flying_view(mission, 0.5 * k))
        await until(pilot, lambda k=k: app.view.elapsed_s == 0.5 * k, f"sample {k}")
        app.draw_frame()
    app.draw_frame()  # the last state in the plots too
    await pilot.pause()


def test_picker_shows_an_invalid_missions_error(snap_compare, missions: Path) -> None:
    app = make_app(missions, None)

    async def run_before(pilot: Any) -> None:
        await until(pilot, lambda: isinstance(app.screen, MissionPickerScreen), "picker")

    assert snap_compare(app, terminal_size=SIZE, run_before=run_before)


def test_picker_summarises_a_valid_mission(snap_compare, missions: Path) -> None:
    app = make_app(missions, None)

    async def run_before(pilot: Any) -> None:
        await until(pilot, lambda: isinstance(app.screen, MissionPickerScreen), "picker")
        await pilot.press("down")

    assert snap_compare(app, terminal_size=SIZE, run_before=run_before)


def test_flight_screen_before_connecting(snap_compare, missions: Path) -> None:
    app = make_app(missions, missions / "circle_obstacle.toml")

    async def run_before(pilot: Any) -> None:
        await until(pilot, lambda: isinstance(app.screen, FlightScreen), "flight screen")
        app.draw_frame()
        app.draw_frame()  # the plots: every other frame

    assert snap_compare(app, terminal_size=SIZE, run_before=run_before)


def test_preflight_report(snap_compare, missions: Path) -> None:
    app = make_app(missions, missions / "circle_obstacle.toml")

    async def run_before(pilot: Any) -> None:
        await until(pilot, lambda: isinstance(app.screen, FlightScreen), "flight screen")
        await pilot.press("c")
        await until(pilot, lambda: app.preflight is not None, "preflight")

    assert snap_compare(app, terminal_size=SIZE, run_before=run_before)


def test_arm_confirmation(snap_compare, missions: Path) -> None:
    app = make_app(missions, missions / "circle_obstacle.toml")

    async def run_before(pilot: Any) -> None:
        await until(pilot, lambda: isinstance(app.screen, FlightScreen), "flight screen")
        session = await connect(pilot)
        session.push(FlightView(link="connected", url=session.url, autopilot="PX4",
                                mode="AUTO.LOITER", landed="ON_GROUND", vehicle_time_s=12.5,
                                u_max=np.ones(4)))
        await pilot.pause()
        app.draw_frame()
        await pilot.press("a")

    assert snap_compare(app, terminal_size=SIZE, run_before=run_before)


def test_flight_screen_tracking(snap_compare, missions: Path) -> None:
    app = make_app(missions, missions / "circle_obstacle.toml")

    async def run_before(pilot: Any) -> None:
        await until(pilot, lambda: isinstance(app.screen, FlightScreen), "flight screen")
        await fly(pilot)

    assert snap_compare(app, terminal_size=SIZE, run_before=run_before)


def test_quit_while_flying_asks(snap_compare, missions: Path) -> None:
    app = make_app(missions, missions / "circle_obstacle.toml")

    async def run_before(pilot: Any) -> None:
        await until(pilot, lambda: isinstance(app.screen, FlightScreen), "flight screen")
        await fly(pilot, until_t=2.0)
        await pilot.press("q")

    assert snap_compare(app, terminal_size=SIZE, run_before=run_before)


def test_help_screen(snap_compare, missions: Path) -> None:
    app = make_app(missions, missions / "circle_obstacle.toml")

    async def run_before(pilot: Any) -> None:
        await until(pilot, lambda: isinstance(app.screen, FlightScreen), "flight screen")
        await pilot.press("question_mark")

    assert snap_compare(app, terminal_size=SIZE, run_before=run_before)


# ------------------------------------------------------------------ the messages' rules
def test_a_queued_view_is_superseded_only_by_a_newer_one_of_its_session() -> None:
    a, b = object(), object()
    first = ViewUpdated(a, FlightView(mode="A"))
    assert first.can_replace(ViewUpdated(a, FlightView(mode="B")))
    assert not first.can_replace(ViewUpdated(b, FlightView(mode="B")))
    assert not first.can_replace(EventsArrived(a, ()))


def test_the_messages_of_a_closed_session_are_dropped(missions: Path) -> None:
    import asyncio

    app = make_app(missions, missions / "circle_obstacle.toml")

    async def drive() -> None:
        async with app.run_test(size=SIZE) as pilot:
            await until(pilot, lambda: isinstance(app.screen, FlightScreen), "flight screen")
            old = await connect(pilot)
            old.push(flying_view(app.mission, 1.0), (UiEvent(21.0, "info", "mode", "seen"),))
            await until(pilot, lambda: app.view.elapsed_s == 1.0, "the view of the session")
            assert any(e.text == "seen" for e in app.events)
            app._set_mission(load_mission(missions / "circle_obstacle.toml"))  # closes `old`
            old.push(flying_view(app.mission, 2.0), (UiEvent(22.0, "info", "mode", "late"),))
            await pilot.pause()
            await pilot.pause()
            assert app.view.elapsed_s == 1.0  # not the closed session's 2.0
            assert not any(e.text == "late" for e in app.events)

    asyncio.run(drive())


def snapshot_at(t: float) -> SessionSnapshot:
    """A flight engine snapshot: tracking at mission time ``t`` (s), vehicle time 30 + t."""
    return SessionSnapshot(
        phase=Phase.TRACKING, link_status=LinkStatus.CONNECTED, heartbeat_age_s=0.2,
        autopilot="PX4", mode="OFFBOARD", armed=True, landed_state="IN_AIR",
        battery_voltage_v=12.3, battery_remaining_pct=80, position_enu=[0.1, 0.2, 1.5],
        velocity_body=[0.5, 0.0, 0.0], yaw_rad=0.0, yaw_rate_rad_s=0.0,
        vehicle_time_s=30.0 + t, progress=0.1, elapsed_s=t, remaining_s=18.0, last_step=None,
        last_u_sent=[0.5, 0.0, 0.0, 0.0], solve_ms_median=2.0, solve_ms_p99=4.0, fallbacks=0,
        V=0.01, margin=0.001, safety_counts={}, missed_periods=0, steps=40, setpoints_sent=40,
        run_dir=None, result=None, reason="", hold_mode="AUTO.LOITER", land_mode="AUTO.LAND",
        external_mode="OFFBOARD",
    )


def test_the_adapter_turns_the_childs_pushes_into_messages(missions: Path) -> None:
    """The frames as the receive thread hands them: events kept until the app listens, then
    handed over in order; each snapshot a ViewUpdated with its view (ENU, the reference now)."""
    mission = load_mission(missions / "circle_obstacle.toml")
    adapter = SessionAdapter(mission, run_dir=Path("run"))
    line = UiEvent(12.0, "info", "vehicle", "ready to fly")
    adapter._on_push(("events", [line]))
    adapter._on_push(("snap", snapshot_at(1.5), "mock pid 7"))  # no one listens: not kept
    posted: list[SessionMessage] = []
    adapter.listen(posted.append)
    assert [type(m) for m in posted] == [EventsArrived]
    assert posted[0].session is adapter and posted[0].events == (line,)
    adapter._on_push(("snap", snapshot_at(2.0), "mock pid 7"))
    (view,) = [m for m in posted if isinstance(m, ViewUpdated)]
    assert view.session is adapter and view.view is adapter.view()
    assert view.view.elapsed_s == 2.0 and view.view.url == "mock pid 7"
    assert view.view.streaming and view.view.mode == "OFFBOARD"
    ref = mission.reference.sample(2.0).eta[:3]
    assert np.allclose(view.view.reference_position, ref)
    adapter._on_pipe_error(EOFError("truncated frame"))
    assert posted[-1].events[0].severity == "critical"
    assert "session pipe" in posted[-1].events[0].text
