"""Screens of the ground station: mission picker, confirmations, quit choice, preflight, help."""

from __future__ import annotations

from collections.abc import Callable
from enum import StrEnum
from pathlib import Path

import numpy as np
from rich.console import Group
from rich.table import Table
from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.screen import ModalScreen, Screen
from textual.widgets import Button, Footer, Header, Markdown, OptionList, Static
from textual.widgets.option_list import Option

from gcs.engine.preflight import mission_numbers
from gcs.geo_origin import OriginError
from gcs.mission import Mission, MissionError, load_mission
from gcs.tui.session import PreflightInfo


def mission_summary(mission: Mission) -> Table:
    """What the picker shows for a valid mission: plan, NMPC, u_max, Theorem 1 margin."""
    t = Table.grid(padding=(0, 1))
    t.add_column(style="dim", no_wrap=True)
    t.add_column()
    t.add_row("name", Text(mission.name, style="bold"))
    t.add_row("about", mission.description or "-")
    t.add_row("file", str(mission.path))
    p = mission.plan
    t.add_row(
        "plan",
        f"{mission.trajectory_type}, track {p.track_duration_s:.1f} s, hold {p.hold_s:.1f} s, "
        f"{'land' if p.land else 'stay airborne'}",
    )
    t.add_row("take-off", f"{mission.vehicle.takeoff_altitude:.2f} m")
    obs = ", ".join(
        f"{o.name} r {o.radius:.2f} / r_s {o.safety_radius:.2f} m" for o in mission.obstacles
    )
    t.add_row("obstacles", obs or "none")
    c = mission.controller
    horizon = getattr(c, "N", getattr(c, "horizon", "?"))
    t.add_row(
        "NMPC",
        f"N={horizon}, delta={1000 * c.delta:.0f} ms, solver {c.solver}, stability "
        f"constraint {'on' if c.stability_constraint else 'off'}",
    )
    t.add_row("u_max", f"{np.round(mission.vehicle.model.u_max, 3).tolist()} (m/s x3, rad/s)")
    try:
        th = mission_numbers(mission).theorem
        style = "green" if th.satisfied else "yellow"
        t.add_row("Theorem 1", Text(th.describe().removeprefix("Theorem 1: "), style=style))
        if not th.satisfied:
            t.add_row(
                "",
                Text(
                    "no recursive-feasibility guarantee: the certified fallback h(x) may "
                    "saturate. The flight may still be fine.",
                    style="yellow",
                ),
            )
    except Exception as exc:  # noqa: BLE001 - show, never crash the picker
        t.add_row("Theorem 1", Text(f"not computed: {exc}", style="red"))
    return t


class MissionPickerScreen(Screen[Mission | None]):
    """Lists ``missions_dir/*.toml``; the highlighted file is validated and summarised (or its
    error shown); Enter flies the highlighted mission if it is valid. ``place`` loads a file
    as the flight will place it (default :func:`gcs.mission.load_mission`; the station passes
    one that places a vehicle-origin mission at the vehicle's origin); it raises MissionError,
    OriginError (the vehicle did not tell its origin) or ValueError."""

    BINDINGS = [
        Binding("escape", "back", "Back"),
        Binding("r", "reload", "Re-validate"),
        Binding("q", "app.quit", "Quit"),
    ]

    def __init__(
        self, missions_dir: Path, extra: Path | None = None, can_go_back: bool = False,
        place: Callable[[Path], Mission] = load_mission,
    ) -> None:
        super().__init__()
        self.missions_dir = missions_dir
        self.place = place
        paths = sorted(missions_dir.glob("*.toml")) if missions_dir.is_dir() else []
        if extra is not None and extra.resolve() not in [p.resolve() for p in paths]:
            paths.insert(0, extra)
        self.paths: list[Path] = paths
        self.start_index = 0
        if extra is not None:
            self.start_index = [p.resolve() for p in paths].index(extra.resolve())
        self.can_go_back = can_go_back
        self._cache: dict[Path, Mission | Exception] = {}

    def compose(self) -> ComposeResult:
        yield Header()
        with Horizontal(id="picker"):
            with Vertical(id="picker-left"):
                yield Static("↑↓ browse · Enter fly", classes="hint")
                yield OptionList(
                    *[Option(p.stem, id=str(i)) for i, p in enumerate(self.paths)],
                    id="mission-list",
                )
            with VerticalScroll(id="picker-detail"):
                yield Static(id="mission-detail")
        yield Footer()

    def on_mount(self) -> None:
        self.sub_title = f"pick a mission from {self.missions_dir}/"
        ol = self.query_one("#mission-list", OptionList)
        if self.paths:
            ol.highlighted = self.start_index
            self._show(self.start_index)
        else:
            self.query_one("#mission-detail", Static).update(
                Text(f"no *.toml missions in {self.missions_dir}", style="bold red")
            )
        ol.focus()

    def _load(self, path: Path) -> Mission | Exception:
        if path not in self._cache:
            try:
                self._cache[path] = self.place(path)
            except (MissionError, OriginError, ValueError) as exc:
                self._cache[path] = exc
        return self._cache[path]

    def _show(self, index: int) -> None:
        result = self._load(self.paths[index])
        detail = self.query_one("#mission-detail", Static)
        if isinstance(result, OriginError):
            msg = Text("CANNOT PLACE THE MISSION\n\n", style="bold red")
            msg.append(str(result))
            msg.append("\n\nIts origin is the vehicle's own: connect to the vehicle, or press "
                       "r to ask again.", style="dim")
            detail.update(msg)
        elif isinstance(result, Exception):
            msg = Text("INVALID MISSION\n\n", style="bold red")
            msg.append(str(result))
            msg.append("\n\nFix the file (see missions/README.md) or pick another.", style="dim")
            detail.update(msg)
        else:
            from rich.syntax import Syntax  # lazy: Pygments (~30 ms) only to show a mission file

            detail.update(
                Group(
                    mission_summary(result),
                    Text(f"\n{result.path}:", style="dim"),
                    Syntax(result.text, "toml", theme="ansi_dark", background_color="default"),
                )
            )

    def on_option_list_option_highlighted(self, event: OptionList.OptionHighlighted) -> None:
        if event.option_index is not None:
            self._show(event.option_index)

    def on_option_list_option_selected(self, event: OptionList.OptionSelected) -> None:
        result = self._load(self.paths[event.option_index])
        if isinstance(result, Exception):
            self.notify(str(result), title="invalid mission", severity="error")
            return
        self.dismiss(result)

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        if action == "back":
            return self.can_go_back
        return True

    def action_reload(self) -> None:
        """Validate the files again (after editing them in another window)."""
        self._cache.clear()
        ol = self.query_one("#mission-list", OptionList)
        if ol.highlighted is not None:
            self._show(ol.highlighted)
        self.notify("missions re-validated", timeout=2)

    def action_back(self) -> None:
        if self.can_go_back:
            self.dismiss(None)


class ConfirmScreen(ModalScreen[bool]):
    """Yes/no for a dangerous action: y or Enter confirms, n or Escape cancels."""

    BINDINGS = [
        Binding("y", "answer(True)", "Yes"),
        Binding("n,escape", "answer(False)", "No"),
    ]

    def __init__(self, title: str, question: str) -> None:
        super().__init__()
        self.title_text = title
        self.question = question

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Static(Text(self.title_text, style="bold"), classes="dialog-title")
            yield Static(self.question)
            with Horizontal(classes="buttons"):
                yield Button("Yes (y)", variant="warning", id="yes")
                yield Button("No (n)", variant="primary", id="no")

    def on_mount(self) -> None:
        self.query_one("#yes", Button).focus()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        self.dismiss(event.button.id == "yes")

    def action_answer(self, yes: bool) -> None:
        self.dismiss(yes)


class QuitChoice(StrEnum):
    """What the operator chose on :class:`QuitScreen` (the buttons' ids)."""

    LAND = "land"
    HOLD = "hold"
    CANCEL = "cancel"


class QuitScreen(ModalScreen[QuitChoice]):
    """Quitting while flying: land then quit, hold then quit, or cancel."""

    BINDINGS = [
        Binding("l", "choose('land')", "Land, then quit"),
        Binding("h", "choose('hold')", "Hold, then quit"),
        Binding("c,escape", "choose('cancel')", "Cancel"),
    ]

    def __init__(self, owns_vehicle: bool) -> None:
        super().__init__()
        self.owns_vehicle = owns_vehicle

    def compose(self) -> ComposeResult:
        note = (
            "The vehicle is flying. Choose what it does before the ground station exits:\n"
            "  Land: switch to the land mode (PX4 AUTO.LAND, ArduPilot LAND)"
            + (" and wait until it is on the ground" if self.owns_vehicle else "")
            + "\n  Hold: switch to Hold (PX4 AUTO.LOITER, ArduPilot BRAKE), the vehicle's own "
            "position hold\n"
            "  Cancel: keep flying under the NMPC"
        )
        if self.owns_vehicle:
            note += "\n(The bundled mock stops with the ground station.)"
        with Vertical(classes="dialog"):
            yield Static(Text("Quit while flying?", style="bold"), classes="dialog-title")
            yield Static(note)
            with Horizontal(classes="buttons"):
                yield Button("Land (l)", variant="warning", id="land")
                yield Button("Hold (h)", variant="default", id="hold")
                yield Button("Cancel (c)", variant="primary", id="cancel")

    def on_mount(self) -> None:
        self.query_one("#cancel", Button).focus()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        self.dismiss(QuitChoice(str(event.button.id)))

    def action_choose(self, choice: str) -> None:
        self.dismiss(QuitChoice(choice))


class PreflightScreen(ModalScreen[None]):
    """The preflight report after connecting; Enter/Escape closes it."""

    BINDINGS = [Binding("escape,enter,o", "close", "OK")]

    def __init__(self, info: PreflightInfo) -> None:
        super().__init__()
        self.info = info

    def compose(self) -> ComposeResult:
        style = "bold green" if self.info.ok else "bold red"
        body = Text()
        for line in self.info.lines:
            body.append(line + "\n")
        if self.info.ok:
            body.append("\nArming is allowed: press a to arm.", style="green")
        else:
            body.append("\nArming is blocked until preflight passes.", style="red")
        with Vertical(classes="dialog wide"):
            yield Static(
                Text(f"Preflight: {self.info.headline}", style=style), classes="dialog-title"
            )
            yield Static(body)
            with Horizontal(classes="buttons"):
                yield Button("OK (Enter)", variant="primary", id="ok")

    def on_mount(self) -> None:
        self.query_one("#ok", Button).focus()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        self.dismiss(None)

    def action_close(self) -> None:
        self.dismiss(None)


HELP_TEXT = """\
# gcs fly: keys

| key | action | notes |
|---|---|---|
| `c` | connect | starts the bundled mock unless `--connect URL`; runs preflight |
| `a` | arm | after a passed preflight; confirm. The vehicle disarms if no take-off follows |
| `t` | take off | arms if needed, climbs to the take-off altitude, holds; confirm |
| `s` | start mission | NMPC tracking of the reference, hold, land (plan); confirm |
| `p` | pause / resume | pause holds position (Hold), resume continues the NMPC |
| `l` | land | lands now |
| `x` | ABORT | immediate hold, then land; no confirmation |
| `m` | missions | pick another mission (on the ground only) |
| `?` `F1` | help | this screen |
| `q` `Ctrl+Q` | quit | while flying asks: land / hold / cancel |
| `Ctrl+P` | command palette | every action above by name |

# Panels

- **Vehicle**: link, heartbeat age, autopilot and its modes, mode, armed, landed state, battery,
  position / velocity (ENU: x east, y north, z up; m, m/s), yaw (deg CCW from east), vehicle time.
- **Mission**: name, phase, progress, elapsed / remaining, preflight verdict.
- **Controller**: NMPC solve time median / p99 (ms), iterations, fallbacks, Lyapunov V (and
  the disturbance estimate: wind ENU m/s fed to the NMPC), stability-constraint margin,
  missed control periods, safety-event counts.
- **Inputs**: one bar per axis, |u_i| against u_max_i (yellow >= 80 %, red at the bound).
- **Top view**: reference (grey), flown path (cyan), NMPC predicted horizon (magenta),
  obstacles (red) with their safety radius r_s (orange dots), vehicle (@) and heading.
- **Altitude**: z over vehicle time, flown and reference.
- **Events**: STATUSTEXT from the vehicle, safety events, mode changes, operator actions.

The control loop runs in the flight session's own process and never waits for the screen,
which draws the latest state the session sent (4 Hz, plots 2 Hz); the *missed* count shows
whether the loop ever overran its control period.

Press Escape to close.
"""


class HelpScreen(ModalScreen[None]):
    """Keys and panels."""

    BINDINGS = [Binding("escape,q,question_mark,f1", "close", "Close")]

    def compose(self) -> ComposeResult:
        with VerticalScroll(classes="dialog help"):
            yield Markdown(HELP_TEXT)

    def action_close(self) -> None:
        self.dismiss(None)
