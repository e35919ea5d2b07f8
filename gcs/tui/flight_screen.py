"""The main screen of ``gcs fly``: every panel, and the operator keys (:data:`OPERATOR_COMMANDS`),
which live on this screen so that they are inactive (and not in the footer) while the mission
picker or a dialog is in front. The screen keeps no vehicle state: the app hands it what to
draw (:meth:`FlightScreen.show_panels`, :meth:`FlightScreen.show_plots`,
:meth:`FlightScreen.add_event`). Frames and units: see :mod:`gcs.tui.view`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Vertical, VerticalScroll
from textual.screen import Screen
from textual.widgets import Footer, Header

from gcs.tui.view import FlightHistory, FlightView, UiEvent
from gcs.tui.widgets import (
    AltitudePlot,
    EventLog,
    HealthPanel,
    InputBars,
    MissionPanel,
    StatusPanel,
    TopDownPlot,
)

__all__ = ["OPERATOR_COMMANDS", "PANEL_TITLES", "FlightScreen"]

#: (action, key, footer label, palette help) for every operator command.
OPERATOR_COMMANDS: tuple[tuple[str, str, str, str], ...] = (
    (
        "connect",
        "c",
        "Connect",
        "Connect to the vehicle (bundled mock unless --connect) and run preflight",
    ),
    ("arm", "a", "Arm", "Arm the vehicle (needs a passed preflight)"),
    ("takeoff", "t", "Take off", "Take off to the mission's take-off altitude"),
    ("start_mission", "s", "Start", "Start NMPC tracking of the mission"),
    ("pause_resume", "p", "Pause", "Pause (hold position) or resume the mission"),
    ("land", "l", "Land", "Land now"),
    ("abort", "x", "ABORT", "Immediate hold, then land"),
)

#: Widget id -> border title of every panel.
PANEL_TITLES = {
    "status": "Vehicle",
    "mission": "Mission",
    "health": "Controller",
    "inputs": "Inputs |u| / u_max",
    "topdown": "Top view",
    "altitude": "Altitude",
    "events": "Events",
}


class FlightScreen(Screen[None]):
    """The main screen: all panels; the operator keys call the app's actions.
    ``backlog``: the event-log lines that came before this screen existed."""

    HORIZONTAL_BREAKPOINTS = [(0, "-narrow"), (110, "-wide")]
    VERTICAL_BREAKPOINTS = [(0, "-short"), (34, "-tall")]
    BINDINGS = [
        *[Binding(key, f"app.{action}", label) for action, key, label, _ in OPERATOR_COMMANDS],
        Binding("m", "app.pick_mission", "Mission", show=False),  # in help and palette
    ]

    def __init__(self, backlog: Iterable[UiEvent] = ()) -> None:
        super().__init__()
        self._backlog = list(backlog)

    def compose(self) -> ComposeResult:
        yield Header()
        with Vertical(id="body"):
            with VerticalScroll(id="left"):
                yield StatusPanel(id="status", classes="panel")
                yield MissionPanel(id="mission", classes="panel")
                yield HealthPanel(id="health", classes="panel")
                yield InputBars(id="inputs", classes="panel")
            with Vertical(id="right"):
                yield TopDownPlot(id="topdown", classes="plot")
                yield AltitudePlot(id="altitude", classes="plot")
                yield EventLog(id="events", classes="panel", wrap=True, markup=False, max_lines=500)
        yield Footer(compact=True, show_command_palette=False)  # ^p: listed in the help

    def on_mount(self) -> None:
        for wid, title in PANEL_TITLES.items():
            self.query_one(f"#{wid}").border_title = title
        log = self.query_one(EventLog)
        for ev in self._backlog:
            log.add(ev)
        self._backlog = []

    @property
    def composed(self) -> bool:
        """True once the panels exist (drawing before that is skipped)."""
        return bool(self.query(StatusPanel))

    def add_event(self, ev: UiEvent) -> None:
        """One more line in the event log (kept for :meth:`on_mount` if not composed yet)."""
        logs = self.query(EventLog)
        if not logs:
            self._backlog.append(ev)
        for log in logs:
            log.add(ev)

    def show_panels(
        self, v: FlightView, mission_name: str, preflight: str, preflight_ok: bool | None,
        hint: str,
    ) -> None:
        """The text panels: Vehicle, Mission (``preflight`` verdict line, None: not run; the
        ``hint`` of the next keys), Controller, Inputs."""
        self.query_one(StatusPanel).show(v)
        self.query_one(MissionPanel).show(v, mission_name, preflight, preflight_ok, hint)
        self.query_one(HealthPanel).show(v)
        self.query_one(InputBars).show(v)

    def show_plots(
        self, ref_path: np.ndarray | None, history: FlightHistory, v: FlightView,
        obstacles: Sequence,
    ) -> None:
        """The top view (reference, flown path, horizon, obstacles, vehicle) and altitude."""
        self.query_one(TopDownPlot).show(ref_path, history, v, obstacles)
        self.query_one(AltitudePlot).show(history)
