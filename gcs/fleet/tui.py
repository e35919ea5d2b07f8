"""`gcs fly FLEET`: the fleet in the terminal. One row per vehicle (link, mode, phase, position
error, solve time), a shared top view (shared ENU frame: references, flown paths, NMPC horizons,
vehicles with a circle of min_separation / 2 around each: two circles overlap exactly when the
pair is below the limit), events; keys act on the selected vehicle or on all (``a`` toggles).

Keys: ``c`` connect + preflight (starts the bundled mocks), ``t`` take off (one after another),
``s`` start missions (together), ``p`` pause / ``r`` resume, ``l`` land (one after another),
``x`` ABORT every vehicle at once, without confirmation (Hold, then land where it stands),
``q`` quit (aborts airborne vehicles and waits until they are down).

The flight (:class:`gcs.fleet.flight.FleetFlight`) runs in this process: its commands on one
worker thread, in order; every vehicle's control loop on its own thread (as headless). Event-log
lines reach the app as typed messages (:class:`VehicleEvent` from the vehicles' sessions,
:class:`StationNote` from the command worker and the keys), posted thread-safely and written by
their ``on_...`` handlers; the rows and the top view are drawn from the flight's snapshots at
4 Hz.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.message import Message
from textual.widgets import DataTable, Footer, Header, RichLog, Static
from textual_plotext import PlotextPlot

from gcs.engine.types import SessionEvent
from gcs.events import EventKind
from gcs.fleet.flight import FleetFlight
from gcs.fleet.schema import Fleet
from gcs.tui.view import circle_xy, equal_aspect_limits, thin

COLOURS = ["cyan", "magenta", "green", "yellow", "blue", "red", "white", "orange"]


class VehicleEvent(Message):
    """An engine event of the vehicle ``name`` (its session's :class:`SessionEvent`)."""

    def __init__(self, name: str, event: SessionEvent) -> None:
        super().__init__()
        self.name = name
        self.event = event


class StationNote(Message):
    """A line of the station's own (queued, done, FAILED, ABORT, quit, the web view's URL)."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.text = text


class FleetTopView(PlotextPlot):
    """All vehicles on one top view, shared frame (x east, y north, m)."""

    def show(self, fleet: Fleet, refs: dict[str, np.ndarray], paths: dict[str, deque],
             positions: dict[str, np.ndarray | None], horizons: dict[str, np.ndarray | None],
             selected: str | None) -> None:
        plt = self.plt
        plt.clear_data()
        plt.clear_figure()
        plt.title("fleet top view (x east, y north) m")
        xs: list[float] = []
        ys: list[float] = []
        for ob in fleet.obstacles:
            cx, cy = circle_xy(np.asarray(ob.center, float), float(ob.radius))
            plt.plot(cx, cy, marker="braille", color="red")
            xs += cx
            ys += cy
        half = fleet.min_separation / 2.0
        for i, v in enumerate(fleet.vehicles):
            col = COLOURS[i % len(COLOURS)]
            ref = refs[v.name]
            plt.plot(ref[:, 0].tolist(), ref[:, 1].tolist(), marker="braille", color="gray")
            xs += ref[:, 0].tolist()
            ys += ref[:, 1].tolist()
            pts = thin(list(paths[v.name]), 300)
            if pts:
                plt.plot([p[0] for p in pts], [p[1] for p in pts], marker="braille", color=col,
                         label=v.name + (" *" if v.name == selected else ""))
            hz = horizons.get(v.name)
            if hz is not None and len(hz):
                plt.plot(hz[:, 0].tolist(), hz[:, 1].tolist(), marker="dot", color=col)
            p = positions.get(v.name)
            if p is not None:
                cx, cy = circle_xy(p, half, 32)
                plt.plot(cx, cy, marker="braille", color=col)
                plt.scatter([float(p[0])], [float(p[1])], marker="@", color=col)
        w, h = max(self.size.width - 8, 10), max(self.size.height - 4, 5)
        if xs:
            (x0, x1), (y0, y1) = equal_aspect_limits(np.array(xs), np.array(ys), w, h)
            plt.xlim(x0, x1)
            plt.ylim(y0, y1)
        self.refresh()


class FleetApp(App[int]):
    """The fleet station (see the module docstring)."""

    CSS = """
    #rows { height: auto; max-height: 12; }
    #status { height: 2; }
    #top { height: 1fr; }
    #events { height: 8; }
    """
    BINDINGS = [
        Binding("c", "connect", "connect"),
        Binding("t", "takeoff", "take off"),
        Binding("s", "start", "start"),
        Binding("p", "pause", "pause"),
        Binding("r", "resume", "resume"),
        Binding("l", "land", "land"),
        Binding("x", "abort", "ABORT all", priority=True),
        Binding("a", "toggle_all", "selected/all"),
        Binding("q", "quit_fleet", "quit"),
    ]
    POLL_HZ = 4.0

    def __init__(
        self, fleet: Fleet, run_dir: Path, time_scale: float = 1.0,
        mock_options: dict[str, Any] | None = None, web: Any = None,
        flight_factory: Callable[..., FleetFlight] = FleetFlight,
    ) -> None:
        """``web``: a checked :class:`gcs.web.live.WebOptions` (``--web``): the read-only web
        view of the fleet, served from this process while the app runs; None: none.
        ``flight_factory``: builds the flight, with :class:`FleetFlight`'s arguments (the
        snapshot tests pass a scripted one)."""
        super().__init__()
        self.fleet = fleet
        self.web = web
        self._web_stack = contextlib.ExitStack()
        self.flight = flight_factory(fleet, run_dir, time_scale=time_scale,
                                     mock_options=mock_options, on_event=self._event)
        self.all_selected = True
        self._jobs: queue.Queue[tuple[str, Callable[[], Any]] | None] = queue.Queue()
        self._busy = ""
        self._worker = threading.Thread(target=self._work, name="fleet-tui-commands",
                                        daemon=True)
        ts = np.linspace(0.0, fleet.track_duration_s, 300)
        self._refs = {v.name: v.reference_positions(ts) for v in fleet.vehicles}
        self._paths: dict[str, deque] = {v.name: deque(maxlen=3000) for v in fleet.vehicles}
        self.opened = False
        self.quitting = False

    # ------------------------------------------------------------------ layout
    def compose(self) -> ComposeResult:
        yield Header(show_clock=False)
        yield DataTable(id="rows", cursor_type="row", zebra_stripes=True)
        yield Static(id="status")
        yield FleetTopView(id="top")
        yield RichLog(id="events", max_lines=500, wrap=False)
        yield Footer()

    def on_mount(self) -> None:
        self.title = f"gcs fly {self.fleet.name}"
        table = self.query_one("#rows", DataTable)
        table.add_columns("vehicle", "sysid", "link", "mode", "armed", "phase", "err m",
                          "solve ms", "missed")
        for v in self.fleet.vehicles:
            table.add_row(v.name, str(v.sysid), "-", "-", "-", "-", "-", "-", "-", key=v.name)
        self._worker.start()
        if self.web is not None:  # pulls snapshots on its own thread, never blocks a loop
            # lazy: the web view (gcs.web) only with --web
            from gcs.web.live import fleet_sources, serving

            self._web_stack.enter_context(serving(
                self.web, fleet_sources(lambda: self.flight), title=self.fleet.name,
                separation_m=self.fleet.min_separation,
                say=self._note))
        self.set_interval(1.0 / self.POLL_HZ, self._poll)
        self._poll()

    # ------------------------------------------------------------------ commands
    def targets(self) -> list[str] | None:
        """The vehicles a key acts on: None = all, else [the selected one]."""
        if self.all_selected:
            return None
        table = self.query_one("#rows", DataTable)
        row = table.cursor_row
        return [self.fleet.vehicles[max(0, min(row, len(self.fleet.vehicles) - 1))].name]

    def _submit(self, what: str, fn: Callable[[], Any]) -> None:
        self._note(f"queued: {what}")  # before the worker can say it is done
        self._jobs.put((what, fn))

    def _work(self) -> None:
        while (item := self._jobs.get()) is not None:
            what, fn = item
            self._busy = what
            try:
                fn()
                self._note(f"done: {what}")
            except Exception as exc:
                self._note(f"FAILED: {what}: {exc}")
            finally:
                self._busy = ""

    def _note(self, text: str) -> None:
        """A station line for the log (from any thread)."""
        self.post_message(StationNote(text))

    def _event(self, name: str, ev: SessionEvent) -> None:
        """The flight's event callback (a vehicle's session thread)."""
        if ev.kind != EventKind.SAFETY_FALLBACK:
            self.post_message(VehicleEvent(name, ev))

    def on_station_note(self, message: StationNote) -> None:
        self.query_one("#events", RichLog).write(f"[fleet] {message.text}")

    def on_vehicle_event(self, message: VehicleEvent) -> None:
        ev = message.event
        t = f"{ev.t_vehicle_s:7.2f}" if ev.t_vehicle_s is not None else "      -"
        self.query_one("#events", RichLog).write(f"{t} {message.name}: {ev.kind}: {ev.message}")

    def action_connect(self) -> None:
        if self.opened:
            return
        self.opened = True
        self._submit("connect + preflight", self.flight.open)

    def action_takeoff(self) -> None:
        names = self.targets()
        self._submit(f"take off {names or 'all'}", lambda: self.flight.takeoff(names))

    def action_start(self) -> None:
        names = self.targets()
        self._submit(f"start {names or 'all'}", lambda: self.flight.start_missions(names))

    def action_pause(self) -> None:
        self.flight.pause(self.targets())

    def action_resume(self) -> None:
        self.flight.resume(self.targets())

    def action_land(self) -> None:
        names = self.targets()
        self._submit(f"land {names or 'all'}", lambda: self.flight.land(names))

    def action_abort(self) -> None:
        """Every vehicle, at once, no confirmation."""
        self._note("ABORT: every vehicle holds, then lands")
        self.flight.abort(reason="operator abort (fleet)")

    def action_toggle_all(self) -> None:
        self.all_selected = not self.all_selected

    def action_quit_fleet(self) -> None:
        if self.quitting:
            return
        self.quitting = True

        def down() -> None:
            if self.flight.airborne:
                self.flight.abort(reason="operator quit")
                self.flight.wait_landed()

        self._note("quit: landing airborne vehicles first")
        threading.Thread(target=lambda: (down(), self.call_from_thread(self.exit, 0)),
                         daemon=True).start()

    def on_unmount(self) -> None:
        self._jobs.put(None)
        try:
            self.flight.close()
        finally:
            self._web_stack.close()  # after the flight: the pages get its last state

    # ------------------------------------------------------------------ view
    def _poll(self) -> None:
        table = self.query_one("#rows", DataTable)
        snaps = self.flight.snapshots()
        positions: dict[str, np.ndarray | None] = {}
        horizons: dict[str, np.ndarray | None] = {}
        for v in self.fleet.vehicles:
            snap = snaps.get(v.name)
            p = self.flight.position_of(v.name)
            positions[v.name] = p
            if p is not None:
                self._paths[v.name].append(p.tolist())
            hz = self.flight.board.horizon(v.name)
            horizons[v.name] = None if hz is None else hz.positions
            if snap is None:
                continue
            err = "-"
            if snap.position_enu is not None and snap.elapsed_s > 0:
                ref = v.mission.reference.sample(snap.elapsed_s).eta[:3]
                err = f"{float(np.linalg.norm(np.asarray(snap.position_enu) - ref)):.2f}"
            cells = [
                snap.link_status, snap.mode, "yes" if snap.armed else "no", str(snap.phase),
                err,
                "-" if snap.solve_ms_median is None else f"{snap.solve_ms_median:.2f}",
                str(snap.missed_periods),
            ]
            for col, val in zip(range(2, 9), cells, strict=True):
                table.update_cell_at((self._row(v.name), col), val, update_width=True)
        seps = self.flight.separations()
        known = [d for d in seps.values() if d is not None]
        sel = "ALL vehicles" if self.all_selected else f"vehicle {self.targets()[0]}"
        now = "-" if not known else f"{min(known):.2f} m"
        status = (
            f"keys act on: {sel} (a toggles)   separation now {now}, limit "
            f"{self.fleet.min_separation:g} m, breaches {len(self.flight.monitor.breaches)}"
            + (f"   busy: {self._busy}" if self._busy else "")
        )
        self.query_one("#status", Static).update(status)
        selected = None if self.all_selected else self.targets()[0]
        self.query_one("#top", FleetTopView).show(
            self.fleet, self._refs, self._paths, positions, horizons, selected
        )

    def _row(self, name: str) -> int:
        return [v.name for v in self.fleet.vehicles].index(name)


def run_fleet_app(
    fleet: Fleet, run_dir: Path, time_scale: float, mock_options: dict[str, Any] | None = None,
    web: Any = None,
) -> int:
    """Run the fleet station until the operator quits; returns its exit code. ``web``: see
    :class:`FleetApp`."""
    return int(FleetApp(fleet, run_dir, time_scale, mock_options, web=web).run() or 0)
