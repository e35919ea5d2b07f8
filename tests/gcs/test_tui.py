"""`gcs fly` (Textual) driven by Textual's Pilot against the real bundled sitl-mock process.

One flight at --speed 2 (env GCS_TUI_TEST_SPEED; at 5 a loaded 2-core machine can starve the
10 ms control period): pick a mission in the picker (an invalid one shows its error and
cannot be flown), arming refused before preflight, connect + preflight (Theorem 1 shown), arm,
take off, start, telemetry and mode update, u bars and event log react, pause (the mission
clock stops, Hold), resume, land with the key; then a second take-off and quit mid-flight:
the quit dialog can be cancelled, and "land" lands the vehicle before the app exits.
Every wait has a timeout; the app's unmount stops the session and the mock.
"""

from __future__ import annotations

import asyncio
import io
import json
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from rich.console import Console

from gcs.tui.app import FlightScreen, GroundStationApp  # noqa: E402
from gcs.tui.screens import (  # noqa: E402
    ConfirmScreen,
    MissionPickerScreen,
    PreflightScreen,
    QuitScreen,
)
from gcs.tui.session import SessionAdapter  # noqa: E402
from gcs.tui.widgets import EventLog, InputBars, StatusPanel  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
SPEED = float(os.environ.get("GCS_TUI_TEST_SPEED", "2"))  # vehicle time / wall time
SIZE = (140, 42)

BROKEN_MISSION = """\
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


def text_of(widget) -> str:
    """Plain text of a Static panel as it renders now."""
    out = io.StringIO()
    console = Console(file=out, width=max(widget.size.width, 60), record=True)
    console.print(widget.content)
    return console.export_text()


def log_text(log: EventLog) -> str:
    return "\n".join(strip.text for strip in log.lines)


async def wait_until(pilot, pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``pred`` every 0.1 s; fail at once when an operator command reports a failure."""
    app = pilot.app
    seen = len(app.events)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return
        failures = [e.text for e in app.events[seen:] if " failed: " in e.text]
        if failures:
            raise AssertionError(f"while waiting for {what}: {failures[0]}")
        await pilot.pause(0.1)
    raise AssertionError(
        f"timed out after {timeout_s} s waiting for {what}; phase {app.view.phase}, "
        f"mode {app.view.mode}, events: {[e.text for e in app.events[-12:]]}"
    )


@pytest.fixture
def missions_dir(tmp_path: Path) -> Path:
    d = tmp_path / "missions"
    d.mkdir()
    shutil.copy(REPO / "missions" / "paper_obstacle.toml", d / "paper_obstacle.toml")
    (d / "a_broken.toml").write_text(BROKEN_MISSION)
    return d


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_fly_mission_from_the_tui(missions_dir: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    app = GroundStationApp(
        mission_path=None,
        missions_dir=missions_dir,
        speed=SPEED,
        session_factory=lambda m: SessionAdapter(m, speed=SPEED, run_dir=run_dir),
    )
    asyncio.run(_fly(app, run_dir))


async def _fly(app: GroundStationApp, run_dir: Path) -> None:
    async with app.run_test(size=SIZE) as pilot:
        # --- mission picker: the broken file comes first and shows its error
        await wait_until(pilot, lambda: isinstance(app.screen, MissionPickerScreen), 10, "picker")
        picker = app.screen
        detail = picker.query_one("#mission-detail")
        await pilot.pause(0.2)
        assert "INVALID MISSION" in text_of(detail)
        assert "safety_radius" in text_of(detail)
        await pilot.press("enter")  # an invalid mission cannot be flown
        await pilot.pause(0.2)
        assert isinstance(app.screen, MissionPickerScreen) and app.mission is None
        await pilot.press("down")
        await wait_until(pilot, lambda: "Theorem 1" in text_of(detail), 10, "mission summary")
        assert "paper_obstacle" in text_of(detail)
        await pilot.press("enter")
        await wait_until(pilot, lambda: isinstance(app.screen, FlightScreen), 10, "flight screen")
        assert app.mission is not None and app.mission.name == "paper_obstacle"

        # --- nothing can be armed before a preflight
        await pilot.press("a")
        await pilot.pause(0.2)
        assert not isinstance(app.screen, ConfirmScreen)
        assert app.session is None and not app.view.armed

        # --- connect: starts the bundled mock, connects, preflight (incl. Theorem 1)
        await pilot.press("c")
        await wait_until(pilot, lambda: isinstance(app.screen, PreflightScreen), 120, "preflight")
        assert app.preflight is not None and app.preflight.ok, app.preflight
        assert any("Theorem 1" in line for line in app.preflight.lines)
        await pilot.press("enter")
        await wait_until(pilot, lambda: isinstance(app.screen, FlightScreen), 5, "preflight closed")
        status = app.screen.query_one(StatusPanel)
        await wait_until(pilot, lambda: "CONNECTED" in text_of(status), 10, "link shown")
        t0 = app.view.vehicle_time_s
        await wait_until(pilot, lambda: (app.view.vehicle_time_s or 0) > (t0 or 0), 10, "time")

        # --- arm (confirmation: No first, then Yes)
        await pilot.press("a")
        await wait_until(pilot, lambda: isinstance(app.screen, ConfirmScreen), 5, "arm confirm")
        await pilot.press("n")
        await pilot.pause(0.3)
        assert not app.view.armed
        await pilot.press("a")
        await wait_until(pilot, lambda: isinstance(app.screen, ConfirmScreen), 5, "arm confirm")
        await pilot.press("y")
        await wait_until(pilot, lambda: app.view.armed, 30, "armed")
        await wait_until(pilot, lambda: "ARMED" in text_of(status), 5, "ARMED shown")

        # --- take off to the mission's altitude (it arms again if PX4 disarmed meanwhile:
        # COM_DISARM_PRFLT is 10 s of vehicle time, 2 s of wall time at --speed 5)
        alt = app.mission.vehicle.takeoff_altitude
        await pilot.press("t")
        await wait_until(pilot, lambda: isinstance(app.screen, ConfirmScreen), 5, "confirm")
        await pilot.press("y")
        await wait_until(pilot, lambda: app.view.phase == "ready", 60, "take-off done")
        assert abs(app.view.position[2] - alt) < 0.2
        assert app.view.landed == "IN_AIR"

        # --- start the mission: OFFBOARD, the vehicle moves, the bars and log react
        log = app.screen.query_one(EventLog)
        bars = app.screen.query_one(InputBars)
        n_lines = len(log.lines)
        await pilot.press("s")
        await wait_until(pilot, lambda: isinstance(app.screen, ConfirmScreen), 5, "confirm")
        await pilot.press("y")
        await wait_until(
            pilot, lambda: app.view.phase == "tracking" and app.view.steps > 5, 60, "tracking"
        )
        await wait_until(pilot, lambda: app.view.mode == "OFFBOARD", 10, "OFFBOARD mode")
        await wait_until(pilot, lambda: "OFFBOARD" in text_of(status), 5, "mode shown")
        p0 = app.view.position.copy()
        await wait_until(
            pilot,
            lambda: float(((app.view.position - p0) ** 2).sum()) ** 0.5 > 0.2,
            30,
            "position to change",
        )
        assert app.view.u is not None and app.view.predicted is not None
        cfg = app.mission.controller
        horizon = getattr(cfg, "N", None) or cfg.horizon
        assert app.view.predicted.shape == (horizon + 1, 8)
        bar_text = text_of(bars)
        shown = [line for line in bar_text.splitlines() if line.strip().startswith("u_")]
        assert len(shown) == 4 and any("█" in line for line in shown), bar_text
        assert "-  /" not in bar_text  # every axis shows a number once u is known
        assert len(log.lines) > n_lines
        assert "OFFBOARD" in log_text(log)  # the mode change is logged

        shot = os.environ.get("GCS_TUI_SCREENSHOT")  # e.g. docs/tui.svg for the README
        if shot:
            await wait_until(pilot, lambda: app.view.progress > 0.45, 60, "screenshot moment")
            await pilot.pause(0.5)
            app.save_screenshot(filename=Path(shot).name, path=str(Path(shot).parent))

        # --- pause: Hold, and the mission clock stops; resume: OFFBOARD, clock runs
        await pilot.press("p")
        await wait_until(pilot, lambda: app.view.phase == "paused", 30, "paused")
        await wait_until(pilot, lambda: app.view.mode == "AUTO.LOITER", 10, "Hold mode")
        e1 = app.view.elapsed_s
        vt1 = app.view.vehicle_time_s
        await wait_until(pilot, lambda: app.view.vehicle_time_s > vt1 + 1.0, 10, "time passes")
        assert app.view.elapsed_s == e1
        await pilot.press("p")
        await wait_until(pilot, lambda: app.view.phase == "tracking", 30, "resumed")
        await wait_until(pilot, lambda: app.view.elapsed_s > e1 + 0.2, 30, "clock runs again")
        assert "paused" in log_text(log) and "resumed" in log_text(log)

        # --- land with the key (interrupts tracking): on the ground, disarmed
        await pilot.press("l")
        await wait_until(
            pilot,
            lambda: app.view.landed == "ON_GROUND" and not app.view.armed,
            90,
            "landed and disarmed",
        )
        assert app.view.position[2] < 0.2

        # --- second take-off (arm and take off in one), then quit while flying: cancel
        # first, then "land"
        await wait_until(pilot, lambda: app.busy is None, 30, "mission job to end")
        await pilot.press("t")
        await wait_until(pilot, lambda: isinstance(app.screen, ConfirmScreen), 5, "confirm")
        await pilot.press("y")
        await wait_until(pilot, lambda: app.view.position[2] > 0.5, 60, "airborne again")
        await pilot.press("q")
        await wait_until(pilot, lambda: isinstance(app.screen, QuitScreen), 5, "quit dialog")
        await pilot.press("c")  # cancel: still running, still flying
        await pilot.pause(0.3)
        assert app.is_running and app.view.flying
        assert not isinstance(app.screen, QuitScreen)
        await pilot.press("q")
        await wait_until(pilot, lambda: isinstance(app.screen, QuitScreen), 5, "quit dialog")
        await pilot.press("l")
        await wait_until(pilot, lambda: not app.is_running, 90, "app to exit after landing")
    assert app.view.landed == "ON_GROUND" and not app.view.armed
    assert (run_dir / "control.csv").is_file()
    assert (run_dir / "events.jsonl").is_file()
    # the mission was cut short by the operator's land: the record says so
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["result"] == "aborted" and summary["ended_landed_disarmed"] is True


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_connect_to_a_given_vehicle_and_quit_on_the_ground(tmp_path: Path) -> None:
    """--connect URL: no mock of its own; preflight passes against the vehicle found there;
    quitting on the ground needs no dialog and leaves the vehicle running, disarmed."""
    from sitl_mock.testing import running_mock

    mission = REPO / "missions" / "hover.toml"
    with running_mock(speed=SPEED, mission=str(mission)) as vehicle:
        url = vehicle.api_url
        app = GroundStationApp(
            mission_path=mission,
            connect_url=url,
            speed=SPEED,
            session_factory=lambda m: SessionAdapter(
                m, url=url, speed=SPEED, run_dir=tmp_path / "run"
            ),
        )
        asyncio.run(_connect_and_quit(app, url))
        assert vehicle.alive()  # the vehicle is not ours to stop


async def _connect_and_quit(app: GroundStationApp, url: str) -> None:
    async with app.run_test(size=SIZE) as pilot:
        await wait_until(pilot, lambda: isinstance(app.screen, FlightScreen), 10, "screen")
        assert app.mission is not None and app.mission.name == "hover"
        await pilot.press("c")
        await wait_until(pilot, lambda: isinstance(app.screen, PreflightScreen), 60, "preflight")
        assert app.preflight.ok, app.preflight
        assert not app.session.owns_vehicle
        await pilot.press("enter")
        status = app.screen.query_one(StatusPanel)
        await wait_until(pilot, lambda: "CONNECTED" in text_of(status), 10, "link shown")
        assert not app.view.flying
        await pilot.press("q")  # on the ground: no quit dialog
        await wait_until(pilot, lambda: not app.is_running, 20, "app to exit")


def test_top_view_limits_keep_metres_equal_on_both_axes() -> None:
    """A cell is about twice as tall as wide: the y span per row must be twice the x span per
    column, and every point (plus the margin) must be inside."""
    import numpy as np

    from gcs.tui.view import equal_aspect_limits

    rng = np.random.default_rng(3)
    for _ in range(50):
        xs, ys = rng.normal(0, rng.uniform(0.1, 20), 30), rng.normal(0, rng.uniform(0.1, 20), 30)
        w, h = int(rng.integers(10, 200)), int(rng.integers(5, 60))
        (x0, x1), (y0, y1) = equal_aspect_limits(xs, ys, w, h, pad=0.5)
        assert (y1 - y0) / h == pytest.approx(2.0 * (x1 - x0) / w, rel=1e-9)
        assert x0 <= xs.min() - 0.5 + 1e-9 and xs.max() + 0.5 <= x1 + 1e-9
        assert y0 <= ys.min() - 0.5 + 1e-9 and ys.max() + 0.5 <= y1 + 1e-9


def test_thinning_bounds_the_points_and_keeps_both_ends() -> None:
    from gcs.tui.view import thin

    for n in (0, 1, 5, 400, 401, 999, 3000):
        values = list(range(n))
        out = thin(values, 400)
        assert len(out) <= 401
        if n:
            assert out[0] == 0 and out[-1] == n - 1
            assert out == sorted(set(out))


def test_a_command_the_operator_cut_short_is_reported_as_interrupted_not_failed() -> None:
    """A take-off cut short by an interrupt is an outcome, no "failed" line (the session's
    command_interrupted event tells it; one a safety action cut short is also notified); a
    refusal is a failure. The outcomes come as CommandFinished messages, as from the worker."""
    from gcs.tui.messages import CommandFinished, Job
    from gcs.tui.protocol import CommandInterrupted, CommandRefused

    app = GroundStationApp(mission_path=REPO / "missions" / "hover.toml", speed=SPEED)

    async def drive() -> tuple[list[tuple[str, str]], list[str]]:
        async with app.run_test(size=SIZE) as pilot:
            await wait_until(pilot, lambda: isinstance(app.screen, FlightScreen), 10, "screen")
            seen = len(app.events)
            notes: list[str] = []
            app.notify = lambda message, **_: notes.append(message)  # type: ignore[method-assign]
            for exc in (
                CommandInterrupted("takeoff interrupted: operator land (landed)", True),
                CommandInterrupted("takeoff interrupted: geofence (landed)", False),
                CommandRefused("not connected: press c first"),
            ):
                app.post_message(CommandFinished(Job.TAKEOFF, error=exc))
            await pilot.pause()
            shown = [(e.severity, e.text) for e in app.events[seen:]]
            return shown, notes

    shown, notes = asyncio.run(drive())
    assert shown == [("warning", "take off failed: not connected: press c first")]
    assert "takeoff interrupted: geofence (landed)" in notes
    assert not any("operator land" in n for n in notes)


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_fly_the_bundled_mock_as_an_arducopter(tmp_path: Path, monkeypatch) -> None:
    """`gcs fly --mock-option autopilot=ardupilot --mock-option prearm_s=2`: the app's own
    session (no factory) hands the options to the bundled mock, which then is an ArduCopter:
    the preflight waits out its PreArm window, the mission flies in GUIDED (hold BRAKE, land
    LAND), the record says ArduPilot."""
    monkeypatch.chdir(tmp_path)  # the default run directory runs/<UTC>_<mission> lands here
    mission = REPO / "missions" / "hover.toml"
    app = GroundStationApp(
        mission_path=mission,
        speed=4.0,
        mock_options={"autopilot": "ardupilot", "prearm_s": "2"},
    )
    asyncio.run(_fly_arducopter(app))
    runs = list((tmp_path / "runs").iterdir())
    assert len(runs) == 1, runs
    summary = json.loads((runs[0] / "summary.json").read_text())
    assert summary["autopilot_modes"] == {"external": "GUIDED", "hold": "BRAKE", "land": "LAND"}
    assert summary["ended_landed_disarmed"] is True
    # the mock ran with the options: its start-up line names the autopilot
    assert "autopilot ardupilot" in (runs[0] / "mock" / "stderr.txt").read_text()


async def _fly_arducopter(app: GroundStationApp) -> None:
    async with app.run_test(size=SIZE) as pilot:
        await wait_until(pilot, lambda: isinstance(app.screen, FlightScreen), 10, "screen")
        await pilot.press("c")
        await wait_until(pilot, lambda: isinstance(app.screen, PreflightScreen), 120, "preflight")
        assert app.preflight is not None and app.preflight.ok, app.preflight
        assert app.session is not None and app.session.owns_vehicle
        await pilot.press("enter")
        status = app.screen.query_one(StatusPanel)
        await wait_until(pilot, lambda: "ArduPilot" in text_of(status), 10, "autopilot shown")
        assert app.view.modes.startswith("GUIDED, hold BRAKE, land LAND"), app.view.modes

        alt = app.mission.vehicle.takeoff_altitude
        await pilot.press("t")
        await wait_until(pilot, lambda: isinstance(app.screen, ConfirmScreen), 5, "confirm")
        await pilot.press("y")
        await wait_until(pilot, lambda: app.view.phase == "ready", 90, "take-off done")
        assert abs(app.view.position[2] - alt) < 0.2

        await pilot.press("s")
        await wait_until(pilot, lambda: isinstance(app.screen, ConfirmScreen), 5, "confirm")
        await pilot.press("y")
        await wait_until(
            pilot, lambda: app.view.phase == "tracking" and app.view.steps > 5, 60, "tracking"
        )
        await wait_until(pilot, lambda: app.view.mode == "GUIDED", 10, "GUIDED mode")

        await pilot.press("l")
        await wait_until(
            pilot,
            lambda: app.view.landed == "ON_GROUND" and not app.view.armed,
            120,
            "landed and disarmed",
        )
        assert app.view.position[2] < 0.2
        await wait_until(pilot, lambda: app.busy is None, 30, "mission job to end")
        await pilot.press("q")  # on the ground: no dialog
        await wait_until(pilot, lambda: not app.is_running, 30, "app to exit")


@pytest.mark.cpu_paced
def test_picker_places_a_vehicle_origin_mission(tmp_path: Path) -> None:
    """A mission whose origin is the vehicle's own is summarised in the picker placed where
    the flight will put it: on the bundled mock, at the mock's home (its first waypoint then
    3.34 m north of it); picked, it is the station's mission with that origin."""
    from controller.geodetic import geo_to_enu
    from gcs.geo_origin import MOCK_HOME, mock_home

    missions = tmp_path / "missions"
    missions.mkdir()
    (missions / "vehicle_route.toml").write_text(
        'name = "vehicle_route"\n[origin]\nsource = "home_position"\n'
        '[trajectory]\ntype = "waypoints"\nmax_speed = 0.8\n'
        'points = [{ lat = 47.397742, lon = 8.545594, alt = 1.5 },\n'
        '          { lat = 47.397772, lon = 8.545594, alt = 1.5 }]\n')
    app = GroundStationApp(mission_path=None, missions_dir=missions, speed=SPEED,
                           session_factory=lambda m: SessionAdapter(m, speed=SPEED,
                                                                    run_dir=tmp_path / "r"))

    async def pick() -> None:
        async with app.run_test(size=SIZE) as pilot:
            await wait_until(pilot, lambda: isinstance(app.screen, MissionPickerScreen), 10,
                             "picker")
            detail = app.screen.query_one("#mission-detail")
            await wait_until(pilot, lambda: "Theorem 1" in text_of(detail), 10, "summary")
            assert "INVALID" not in text_of(detail)
            await pilot.press("enter")
            await wait_until(pilot, lambda: isinstance(app.screen, FlightScreen), 10, "flight")

    asyncio.run(pick())
    m = app.mission
    assert m is not None and m.origin_source == "home_position"
    assert (m.origin.lat, m.origin.lon, m.origin.alt) == MOCK_HOME
    want = geo_to_enu(mock_home({}), 47.397772, 8.545594, MOCK_HOME[2] + 1.5)
    assert m.reference.path.points[1] == pytest.approx(want, abs=1e-6)
    assert want[1] == pytest.approx(3.34, abs=0.01)


@pytest.mark.cpu_paced
def test_picker_placement_while_the_link_is_open(tmp_path: Path) -> None:
    """Connected to a vehicle (its link held by the session), the picker places a
    vehicle-origin mission at the current mission's origin of the same source, and says why
    it cannot when there is none (OriginError naming the source and the link)."""
    from controller.geodetic import GeoPoint
    from gcs.geo_origin import OriginError
    from gcs.mission import load_mission

    path = tmp_path / "vehicle_route.toml"
    path.write_text(
        'name = "vehicle_route"\n[origin]\nsource = "home_position"\n'
        '[trajectory]\ntype = "waypoints"\nmax_speed = 0.8\n'
        'points = [{ lat = 47.0, lon = 8.0, alt = 1.5 },\n'
        '          { lat = 47.00003, lon = 8.0, alt = 1.5 }]\n')
    app = GroundStationApp(mission_path=None, missions_dir=tmp_path,
                           connect_url="udpin:127.0.0.1:14550")
    app.session = object()  # a session holding the link
    with pytest.raises(OriginError, match="home_position.*udpin:127.0.0.1:14550"):
        app._placed_for_picker(path)
    here = GeoPoint(47.0, 8.0, 400.0)
    app.mission = load_mission(path, origin=here)
    m = app._placed_for_picker(path)
    assert m.origin == here and m.reference.path.points[1][1] == pytest.approx(3.34, abs=0.01)
    local = REPO / "missions" / "hover.toml"
    assert app._placed_for_picker(local).origin is None  # a local mission needs no origin
