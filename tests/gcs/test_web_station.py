"""``--web`` on the terminal stations: `gcs fly MISSION`, `gcs run MISSION` (no --headless)
and `gcs fly FLEET` / `gcs run FLEET` serve the read-only live view beside the TUI.

* the options reach the station checked, and bad ones are one line, exit 2, nothing opened;
* (integration) the single-vehicle station (Textual's Pilot, real session process and bundled
  sitl-mock at --speed 2) with a live WebSocket reader: the vehicle appears once connected,
  moves while the TUI flies it, its numbers are the TUI's and, at the end, summary.json's;
  the web server runs in the TUI's process, not in the session process that runs the loop;
* (integration) the fleet station (swap, --speed 2): both vehicles in the shared frame, one
  separation pair, positions the flight's own, each vehicle's last steps and fallbacks its
  own control.csv's.
Every wait has a timeout; every process is the test's own and ends with the app.
"""

from __future__ import annotations

import asyncio
import csv
import json
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fleet_files import swap_with_patient_vehicles
from typer.testing import CliRunner
from webtools import free_port

from gcs.cli import app as cli_app
from gcs.web.live import WebOptions, web_options

REPO = Path(__file__).resolve().parents[2]
HOVER = str(REPO / "missions" / "hover.toml")
PAPER = REPO / "missions" / "paper_obstacle.toml"
SWAP = REPO / "fleets" / "swap.toml"
SPEED = 2.0


# ------------------------------------------------------------------ command line
@pytest.fixture
def stations(monkeypatch: pytest.MonkeyPatch) -> dict[str, list[Any]]:
    """The Textual runners replaced: record the ``web`` each would have been started with."""
    import gcs.fleet.tui
    import gcs.tui.app

    got: dict[str, list[Any]] = {"fly": [], "fleet": []}

    def fake_run_app(*args: Any, web: Any = None) -> int:
        got["fly"].append(web)
        return 0

    def fake_run_fleet_app(*args: Any, web: Any = None) -> int:
        got["fleet"].append(web)
        return 0

    monkeypatch.setattr(gcs.tui.app, "run_app", fake_run_app)
    monkeypatch.setattr(gcs.fleet.tui, "run_fleet_app", fake_run_fleet_app)
    return got


@pytest.mark.parametrize("command", [["fly"], ["run"]])
@pytest.mark.parametrize(("target", "kind"), [(HOVER, "fly"), (str(SWAP), "fleet")])
def test_web_reaches_the_terminal_station(
    command: list[str], target: str, kind: str, stations: dict
) -> None:
    res = CliRunner().invoke(
        cli_app,
        [
            *command,
            target,
            "--web",
            "127.0.0.1:0",
            "--web-token",
            "t0k",
            "--web-tiles",
            "http://127.0.0.1:9/{z}/{x}/{y}.png",
        ],
    )
    assert res.exit_code == 0, res.output
    (web,) = stations[kind]
    assert isinstance(web, WebOptions)
    assert (web.bind.host, web.bind.port, web.bind.token) == ("127.0.0.1", 0, "t0k")
    assert web.tiles == "http://127.0.0.1:9/{z}/{x}/{y}.png"
    assert web.runs_root == Path("runs")


@pytest.mark.parametrize("command", [["fly"], ["run"], ["run", "--headless"]])
@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--web", "0.0.0.0:8000"], "--web-public"),
        (["--web", "nope"], "[HOST:]PORT"),
        (["--web", "8000", "--web-tiles", "ftp://tiles/{z}/{x}/{y}"], "http://"),
        (["--web", "8000", "--web-tiles", "http://tiles/{z}/{x}.png"], "{y}"),
        (["--web", "8000", "--web-tiles", 'http://t/{z}/{x}/{y}"onerror=x'], "quotes"),
        (["--web", "8000", "--web-tiles", "http://t/{z}/{x}/{y} .png"], "blanks"),
        (["--web", "8000", "--web-tiles", "http://t/" + "a" * 600 + "/{z}/{x}/{y}"], "512"),
        (["--web-tiles", "http://t/{z}/{x}/{y}.png"], "needs --web"),
        (["--web-public"], "needs --web"),
    ],
)
def test_bad_web_options_are_one_line_exit_2(
    command: list[str], args: list[str], named: str, stations: dict, tmp_path: Path
) -> None:
    out = ["--out", str(tmp_path / "run")] if "--headless" in command else []
    res = CliRunner().invoke(cli_app, [*command, HOVER, *out, *args])
    assert res.exit_code == 2, res.output
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and named in lines[0], res.stderr
    assert stations == {"fly": [], "fleet": []}  # no screen opened
    assert not (tmp_path / "run").exists()  # nothing flown


def test_the_runners_hand_web_to_the_apps(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """run_app and run_fleet_app build their app with the options they were given."""
    import gcs.fleet.tui
    import gcs.tui.app
    from gcs.fleet import load_fleet

    built: list[Any] = []
    monkeypatch.setattr(gcs.tui.app.GroundStationApp, "run", lambda self: built.append(self))
    monkeypatch.setattr(gcs.fleet.tui.FleetApp, "run", lambda self: built.append(self) or 0)
    opts = web_options("127.0.0.1:0")
    gcs.tui.app.run_app(Path(HOVER), None, None, 1.0, REPO / "missions", None, web=opts)
    gcs.fleet.tui.run_fleet_app(load_fleet(SWAP), tmp_path / "fleet", 1.0, web=opts)
    assert [type(a).__name__ for a in built] == ["GroundStationApp", "FleetApp"]
    assert all(a.web is opts for a in built)


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--web-tiles", "ftp://tiles/{z}/{x}/{y}"], "http://"),
        (["--web", "0.0.0.0:8765"], "--web-public"),
    ],
)
def test_serve_refuses_bad_web_options_in_one_line(
    args: list[str], named: str, tmp_path: Path
) -> None:
    res = CliRunner().invoke(cli_app, ["serve", str(tmp_path), *args])
    assert res.exit_code == 2, res.output
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and named in lines[0], res.stderr


def test_the_url_said_carries_the_token(tmp_path: Path) -> None:
    """What a station shows (gcs fly's Events panel, gcs run's stderr) is the page's URL with
    its token; the page without it is refused."""
    from webtools import get

    from gcs.web.live import serving

    said: list[str] = []
    opts = web_options("127.0.0.1:0", token="s3cret", runs_root=tmp_path)
    with serving(opts, lambda: {}, say=said.append) as srv:
        assert srv is not None
        (line,) = said
        assert line == f"web view (read-only): http://127.0.0.1:{srv.bind.port}/?token=s3cret"
        assert get(srv.bind.port, "/")[0] == 401
        assert get(srv.bind.port, "/?token=s3cret")[0] == 200


def test_the_page_follows_the_stations_mission(tmp_path: Path) -> None:
    """gcs fly --web: no vehicle on the page before connecting; the connected session's after
    ``c``; none once another mission is loaded; after quitting, the last one's state stays
    (the server stops with the app)."""
    from gcs.engine import FlightSession
    from gcs.mission import load_mission
    from gcs.tui.app import FlightScreen, GroundStationApp
    from gcs.tui.session import PreflightInfo
    from gcs.tui.view import FlightView
    from gcs.web.feed import LiveFeed
    from gcs.web.live import adapter_sources

    real = FlightSession(load_mission(PAPER), "udpin:127.0.0.1:9", tmp_path / "s")

    class Pushed:  # what the app and the web view use of a SessionAdapter
        def __init__(self, mission: Any) -> None:
            self.mission, self.run_dir = mission, real.run_dir
            self.url, self.owns_vehicle = "fake", True

        def start(self) -> None:
            pass

        def preflight(self) -> PreflightInfo:
            return PreflightInfo(True, "PASSED")

        def snapshot(self) -> Any:
            return real.snapshot()

        def view(self) -> FlightView:
            return FlightView()

        def listen(self, post: Any) -> None:
            pass

        def close(self) -> None:
            pass

    app = GroundStationApp(mission_path=PAPER, session_factory=Pushed)
    feed = LiveFeed(adapter_sources(lambda: app._watched))

    def on_page() -> list[str]:
        feed.poll()
        return list(json.loads(feed.initial()[1])["vehicles"])

    async def drive() -> None:
        async with app.run_test(size=(140, 42)) as pilot:
            await _until(pilot, lambda: isinstance(app.screen, FlightScreen), 10, "screen")
            assert on_page() == []
            await pilot.press("c")
            await _until(pilot, lambda: app.preflight is not None, 10, "preflight")
            assert on_page() == ["paper_obstacle"]
            app._set_mission(load_mission(HOVER))
            assert on_page() == []
            await pilot.press("escape")
            await pilot.press("c")
            await _until(pilot, lambda: app.session is not None and app.busy is None, 10, "c")
            assert on_page() == ["hover"]
        assert on_page() == ["hover"]  # quit: the last session stays on the page

    try:
        asyncio.run(drive())
    finally:
        real.close()


# ------------------------------------------------------------------ a live reader
class Reader:
    """A WebSocket reader on a thread of its own: the latest state of every vehicle, the
    vehicles' names of the last init, the separation, every message counted; reconnects
    (the server is not up before the app mounts)."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.states: dict[str, dict] = {}
        self.scenes: dict[str, dict] = {}
        self.separation: dict | None = None
        self.messages = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        from websockets.sync.client import connect

        while not self.stop.is_set():
            try:
                with connect(f"ws://127.0.0.1:{self.port}/ws", max_size=None, open_timeout=2) as ws:
                    while not self.stop.is_set():
                        try:
                            self._take(json.loads(ws.recv(timeout=0.5)))
                        except TimeoutError:
                            continue
            except Exception:  # not up yet, or closed at the end: try again
                time.sleep(0.2)

    def _take(self, m: dict) -> None:
        self.messages += 1
        if m["type"] == "init":
            self.scenes = {n: v["scene"] for n, v in m["vehicles"].items()}
            self.states = {n: v["state"] for n, v in m["vehicles"].items() if v["state"]}
        else:
            self.states.update(m["vehicles"])
        self.separation = m.get("separation")

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)


async def _until(pilot: Any, cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        await pilot.pause(0.2)
    raise AssertionError(f"timed out ({timeout_s} s) waiting for {what}")


def _listening_pids(port: int) -> set[int]:
    """The pids holding a listening TCP socket on ``port`` (from /proc; Linux)."""
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as fh:
            for line in fh.readlines()[1:]:
                f = line.split()
                if int(f[1].split(":")[1], 16) == port and f[3] == "0A":
                    inodes.add(f[9])
    pids = set()
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
                if link.startswith("socket:[") and link[8:-1] in inodes:
                    pids.add(int(pid))
        except OSError:
            continue
    return pids


# ------------------------------------------------------------------ gcs fly MISSION --web
@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(400)
def test_fly_with_web_shows_the_tui_flight(tmp_path: Path) -> None:
    from gcs.tui.app import GroundStationApp
    from gcs.tui.screens import ConfirmScreen, PreflightScreen
    from gcs.tui.session import SessionAdapter

    port = free_port()
    run_dir = tmp_path / "run"
    app = GroundStationApp(
        mission_path=PAPER,
        speed=SPEED,
        session_factory=lambda m: SessionAdapter(m, speed=SPEED, run_dir=run_dir),
        web=web_options(f"127.0.0.1:{port}", runs_root=tmp_path),
    )
    reader = Reader(port)
    name = "paper_obstacle"

    async def scenario() -> None:
        async with app.run_test(size=(140, 42)) as pilot:
            await _until(
                pilot,
                lambda: any(
                    "web view (read-only): http://127.0.0.1:" in e.text for e in app.events
                ),
                20,
                "web URL logged",
            )
            await _until(pilot, lambda: reader.messages > 0, 20, "the page's first message")
            assert reader.states == {}  # no session yet: no vehicle on the page
            assert _listening_pids(port) == {os.getpid()}  # served from the TUI's process
            await pilot.press("c")
            await _until(pilot, lambda: isinstance(app.screen, PreflightScreen), 120, "preflight")
            assert app.preflight is not None and app.preflight.ok, app.preflight
            await pilot.press("enter")
            await _until(pilot, lambda: name in reader.states, 20, "the vehicle on the page")
            child = app.session._proc.pid  # the session process: the loop runs there
            assert child != os.getpid() and child not in _listening_pids(port)
            assert reader.scenes[name]["obstacles"][0]["r_s"] == pytest.approx(
                app.mission.obstacles[0].safety_radius
            )
            await pilot.press("t")
            await _until(pilot, lambda: isinstance(app.screen, ConfirmScreen), 5, "confirm")
            await pilot.press("y")
            await _until(pilot, lambda: app.view.phase == "ready", 90, "take-off")
            await pilot.press("s")
            await _until(pilot, lambda: isinstance(app.screen, ConfirmScreen), 5, "confirm")
            await pilot.press("y")
            await _until(
                pilot,
                lambda: (
                    reader.states[name]["phase"] == "tracking" and reader.states[name]["steps"] > 40
                ),
                60,
                "tracking on the page",
            )
            p1 = reader.states[name]["pos"]
            await pilot.pause(1.5)
            st = reader.states[name]
            assert np.linalg.norm(np.subtract(st["pos"], p1)) > 0.3, "did not move on the page"
            assert st["mode"] == "OFFBOARD" and st["armed"] is True
            assert st["horizon"] and len(st["horizon"]) > 5
            # the page and the TUI read the same pushed snapshots: at most a few steps apart
            assert abs(st["steps"] - app.view.steps) < 30
            await pilot.press("l")
            await _until(
                pilot, lambda: app.view.landed == "ON_GROUND" and not app.view.armed, 120, "landed"
            )
            await _until(pilot, lambda: app.busy is None, 30, "jobs done")
            await pilot.press("q")
            await _until(pilot, lambda: not app.is_running, 60, "quit")

    try:
        asyncio.run(scenario())
        summary = json.loads((run_dir / "summary.json").read_text())
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and reader.states[name]["steps"] != summary["steps"]:
            time.sleep(0.1)
        last = reader.states[name]
        assert last["steps"] == summary["steps"]
        assert last["fallbacks"] == summary["fallbacks"]
        assert last["missed_periods"] == summary["missed_periods"]
    finally:
        reader.close()
    assert _listening_pids(port) == set()  # the server ended with the app


# ------------------------------------------------------------------ gcs fly FLEET --web
@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(400)
def test_fleet_station_with_web_shows_both_vehicles(tmp_path: Path) -> None:
    from gcs.fleet import load_fleet
    from gcs.fleet.tui import FleetApp

    port = free_port()
    fleet = load_fleet(swap_with_patient_vehicles(tmp_path))
    run_dir = tmp_path / "run"
    app = FleetApp(
        fleet, run_dir, time_scale=SPEED, web=web_options(f"127.0.0.1:{port}", runs_root=tmp_path)
    )
    reader = Reader(port)

    async def scenario() -> None:
        async with app.run_test(size=(140, 44)) as pilot:
            await pilot.press("c")
            await _until(
                pilot,
                lambda: len(app.flight.reports) == 2 and not app._busy,
                120,
                "connect + preflight",
            )
            await _until(pilot, lambda: set(reader.states) == {"a", "b"}, 20, "both on the page")
            homes = {n: tuple(sc["home"]) for n, sc in reader.scenes.items()}
            assert homes == {v.name: tuple(v.home) for v in fleet.vehicles}  # shared frame
            await pilot.press("t")
            await _until(
                pilot,
                lambda: app.flight.airborne == {"a", "b"} and not app._busy,
                120,
                "both take-offs",
            )
            await pilot.press("s")
            await _until(
                pilot,
                lambda: all(reader.states[n]["phase"] == "tracking" for n in "ab"),
                60,
                "both tracking on the page",
            )
            await pilot.pause(1.0)
            assert reader.separation is not None
            assert reader.separation["min_separation_m"] == fleet.min_separation
            (pair,) = reader.separation["pairs"]
            assert pair == "a-b"
            for n in "ab":  # the page's position is the flight's own, in the shared frame
                p = app.flight.position_of(n)
                assert np.linalg.norm(np.subtract(reader.states[n]["pos"], p)) < 1.0
            await pilot.press("x")
            await _until(
                pilot,
                lambda: not any(s.armed for s in app.flight.snapshots().values()),
                120,
                "down",
            )
            await pilot.press("q")
            await _until(pilot, lambda: not app.is_running, 60, "quit")

    try:
        asyncio.run(scenario())
        for n in "ab":  # the fleet station's record: control.csv, one row per step
            with open(run_dir / n / "control.csv", newline="") as fh:
                rows = list(csv.DictReader(fh))
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and reader.states[n]["steps"] != len(rows):
                time.sleep(0.1)
            assert reader.states[n]["steps"] == len(rows)
            assert reader.states[n]["fallbacks"] == sum(r["fallback"] == "1" for r in rows)
    finally:
        reader.close()
