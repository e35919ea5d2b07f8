"""`gcs fly` main application: panels, operator keys, confirmations, quit handling.

The app never touches the link or the controller directly. Operator commands go to a
:class:`gcs.tui.session.Session` on daemon threads (they block on ACKs and mode changes), each
of which posts a :class:`gcs.tui.messages.CommandFinished` when the session has answered. The
session posts :class:`gcs.tui.messages.ViewUpdated` (its latest state) and
:class:`gcs.tui.messages.EventsArrived` (event-log lines) as the flight process pushes them;
the handlers (``on_command_finished``, ``on_view_updated``, ``on_events_arrived``) keep the
latest view and write the log, and a frame timer draws the panels from the latest view
(``poll_hz``; plots at half that) and samples it into the plot history.

The control loop runs in the session's own process (:class:`gcs.tui.session.SessionAdapter` is
a proxy to a child process), so rendering never holds the GIL it needs and a slow terminal or a
busy redraw cannot delay setpoints; the screen is still kept light: panels repaint without a
re-layout and plots are thinned.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from textual.app import App, SystemCommand
from textual.binding import Binding
from textual.screen import Screen

from gcs.geo_origin import OriginError, load_for_flight, vehicle_source
from gcs.link import load_signing_key
from gcs.mission import Mission, MissionError, load_mission
from gcs.tui.flight_screen import OPERATOR_COMMANDS, FlightScreen
from gcs.tui.messages import (
    EXCLUSIVE_JOBS,
    CommandFinished,
    EventsArrived,
    Job,
    ViewUpdated,
)
from gcs.tui.protocol import CommandInterrupted
from gcs.tui.screens import (
    ConfirmScreen,
    HelpScreen,
    MissionPickerScreen,
    PreflightScreen,
    QuitChoice,
    QuitScreen,
)
from gcs.tui.session import PreflightInfo, Session, SessionAdapter
from gcs.tui.view import FlightHistory, FlightView, UiEvent, next_step_hint, reference_path

__all__ = ["AIRBORNE_PHASES", "FlightScreen", "GroundStationApp", "run_app"]

SessionFactory = Callable[[Mission], Session]

#: Runner phases in which the vehicle is in the air.
AIRBORNE_PHASES = ("takeoff", "ready", "prestream", "tracking", "paused", "hold", "landing")


class GroundStationApp(App[None]):
    """Terminal ground station for one vehicle (see module docstring)."""

    CSS_PATH = "app.tcss"
    TITLE = "gcs fly"
    BINDINGS = [
        Binding("question_mark,f1", "help", "Help", key_display="?"),
        Binding("q", "quit", "Quit"),
    ]

    def __init__(
        self,
        mission_path: Path | None = None,
        connect_url: str | None = None,
        signing_key: Path | None = None,
        speed: float = 1.0,
        missions_dir: Path = Path("missions"),
        session_factory: SessionFactory | None = None,
        poll_hz: float = 4.0,
        mock_options: dict[str, str] | None = None,
        web: Any = None,
    ) -> None:
        """``web``: a checked :class:`gcs.web.live.WebOptions` (``--web``): the read-only web
        view served from this process while the app runs, fed from the snapshots the session
        process pushes (never from the control loop's process); None: no web view."""
        super().__init__()
        self.web = web
        self._web_stack = contextlib.ExitStack()
        #: the session the web view shows: the current one, kept after quitting (its last
        #: state stays on the page), dropped when another mission is loaded
        self._watched: Session | None = None
        self.mission_path = mission_path
        self.connect_url = connect_url
        self.signing_key = signing_key
        self.speed = speed
        self.mock_options = dict(mock_options or {})  # bundled mock only (sitl-mock options)
        self.missions_dir = missions_dir
        self.session_factory = session_factory or self._default_session
        self.poll_hz = poll_hz
        self.mission: Mission | None = None
        self.session: Session | None = None
        self.preflight: PreflightInfo | None = None
        self.view = FlightView()
        self.history = FlightHistory()
        self.ref_path = None
        self.busy: Job | None = None  # the running exclusive operator command
        self.quitting = False
        self.events: list[UiEvent] = []  # every event shown (tests read it)
        self._last_plot_key: Any = None
        self._frames = 0
        self._plot_phase = ""

    # -- set-up -------------------------------------------------------------------------------
    def _default_session(self, mission: Mission) -> Session:
        return SessionAdapter(
            mission,
            url=self.connect_url,
            signing_key=self.signing_key,
            speed=self.speed,
            mock_options=self.mock_options,
        )

    def on_mount(self) -> None:
        # SIGTERM / SIGHUP (terminal closed): no one to ask, so exit at once; unmount still
        # puts a flying vehicle in Hold and stops the bundled mock
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGTERM, signal.SIGHUP):
                loop.add_signal_handler(sig, self._terminated, sig)
        self.push_screen(FlightScreen(self.events))
        self._start_web()
        self.set_interval(1.0 / self.poll_hz, self.draw_frame)
        initial: Path | None = None
        if self.mission_path is not None:
            try:
                self._set_mission(self._placed(self.mission_path))
            except (MissionError, OriginError, ValueError) as exc:
                initial = self.mission_path
                self.notify(str(exc), title="invalid mission", severity="error", timeout=10)
        if self.mission is None:
            self._open_picker(initial)

    def _placed(self, path: Path) -> Mission:
        """The mission as this station's flight places it (:func:`gcs.geo_origin.
        load_for_flight`: a vehicle origin read from the vehicle, or the bundled mock's home)."""
        key = None
        if self.signing_key is not None and self.connect_url is not None:
            key = load_signing_key(self.signing_key)
        return load_for_flight(path, self.connect_url, self.mock_options, key)

    def _placed_for_picker(self, path: Path) -> Mission:
        """The picker's placement (:meth:`_placed`), except while this station's session holds
        the vehicle's link: then a vehicle-origin mission takes the origin the current mission
        was placed at when that came from the same source (the session opened after the pick
        reads it again), and otherwise raises OriginError saying why it cannot ask now."""
        src = vehicle_source(path)
        if src is None or self.connect_url is None or self.session is None:
            return self._placed(path)
        m = self.mission
        if m is not None and m.origin is not None and m.origin_source == src:
            return load_mission(path, origin=m.origin)
        raise OriginError(
            f"{path.name} is placed at the vehicle's {src}, which the station cannot ask for "
            f"while its link to {self.connect_url} is open: restart `gcs fly {path}`")

    def _open_picker(self, extra: Path | None = None) -> None:
        self.push_screen(
            MissionPickerScreen(
                self.missions_dir, extra=extra, can_go_back=self.mission is not None,
                place=self._placed_for_picker,
            ),
            self._picked,
        )

    def _picked(self, mission: Mission | None) -> None:
        if mission is not None:
            self._set_mission(mission)

    def _set_mission(self, mission: Mission) -> None:
        if self.session is not None:
            self._log("operator", "info", "closing the session of the previous mission")
            old, self.session = self.session, None
            self._watched = None
            old.close()
        self.mission = mission
        self.preflight = None
        self.history.clear()
        self.ref_path = reference_path(mission.reference, mission.plan.track_duration_s, n=240)
        self._last_plot_key = None
        self.sub_title = mission.name
        self._log("operator", "info", f"mission {mission.name} loaded from {mission.path}")
        if self.connect_url is None:
            self._log("operator", "info", "press c to start the bundled mock and connect")
        else:
            self._log("operator", "info", f"press c to connect to {self.connect_url}")

    def _start_web(self) -> None:
        """The web view for the app's lifetime (a server that cannot start: a warning in the
        log, the station flies on without it)."""
        if self.web is None:
            return
        # lazy: the web view (gcs.web) only with --web
        from gcs.web.live import adapter_sources, serving

        def say(line: str) -> None:
            self._log("web", "warning" if line.startswith("warning") else "info", line)

        title = "gcs fly" + (f" {self.mission_path.stem}" if self.mission_path else "")
        self._web_stack.enter_context(
            serving(self.web, adapter_sources(lambda: self._watched), title=title, say=say)
        )

    # -- messages from the session and the command workers ----------------------------------
    def on_view_updated(self, message: ViewUpdated) -> None:
        """The current session's latest state (a closed session's late ones are dropped)."""
        if message.session is self.session:
            self.view = message.view

    def on_events_arrived(self, message: EventsArrived) -> None:
        """The current session's event-log lines."""
        if message.session is self.session:
            for ev in message.events:
                self._show_event(ev)

    def on_command_finished(self, message: CommandFinished) -> None:
        """An operator command's outcome: logged (a refusal or failure also notified; one cut
        short by an interrupt is an outcome, not a fault), then its follow-up, then a frame."""
        job, exc = message.job, message.error
        if job in EXCLUSIVE_JOBS:
            self.busy = None
        if isinstance(exc, CommandInterrupted):
            # the session's own command_interrupted event is in the log already
            if not exc.by_operator:  # a safety action took over: say so
                self.notify(str(exc), title=f"{job} interrupted", severity="warning",
                            timeout=8)
        elif exc is not None:
            text = str(exc) or type(exc).__name__
            self._log("operator", "warning", f"{job} failed: {text}")
            self.notify(text, title=f"{job} failed", severity="error", timeout=8)
        elif job in EXCLUSIVE_JOBS and job != Job.MISSION:  # the mission logs its own outcome
            self._log("operator", "info", f"{job}: done")
        self._follow_up(job, message.result, exc)
        self.draw_frame()

    def _follow_up(self, job: Job, result: Any, exc: BaseException | None) -> None:
        """What comes after a command: the preflight report, the plan's landing, quitting (or,
        when the quit choice failed, the operator decides again)."""
        if job in (Job.LAND_AND_QUIT, Job.HOLD_AND_QUIT):
            if exc is None:
                self.exit()
            else:
                self.quitting = False
        elif exc is not None:
            return
        elif job == Job.CONNECT:
            self._preflight_done(result)
        elif job == Job.MISSION:
            self._mission_done(result)

    # -- drawing ------------------------------------------------------------------------------
    def draw_frame(self) -> None:
        """One frame (the timer's, and after each command): sample the latest view into the
        plot history, then draw the panels if the flight screen is in sight."""
        if self.session is None and self.mission is not None:
            self.view = FlightView(u_max=self.mission.vehicle.model.u_max)
        self.history.add(self.view)
        if not self.screen_stack:  # the app is exiting: nothing left to draw on
            return
        if not isinstance(self.screen, FlightScreen) and not self._flight_screen_visible():
            return
        self._render_panels()

    def _flight_screen_visible(self) -> bool:
        return any(isinstance(s, FlightScreen) for s in self.screen_stack[-2:])

    def _render_panels(self) -> None:
        try:
            scr = next(s for s in self.screen_stack if isinstance(s, FlightScreen))
        except StopIteration:
            return
        if not scr.composed:
            return
        v = self.view
        name = self.mission.name if self.mission else "(none)"
        if self.preflight is None:
            pf, pf_ok = "not run (connect first)", None
        else:
            pf, pf_ok = self.preflight.headline, self.preflight.ok
        if self.busy:
            pf = f"{pf}   [{self.busy}...]"
        scr.show_panels(v, name, pf, pf_ok, self.next_step_hint())
        self._frames += 1
        plot_key = (len(self.history), v.steps, v.phase)
        # plots (the costly part) at half the frame rate, and only when something changed
        if plot_key != self._last_plot_key and (
            self._frames % 2 == 0 or v.phase != self._plot_phase
        ):
            self._plot_phase = v.phase
            self._last_plot_key = plot_key
            obstacles = self.mission.obstacles if self.mission else []
            scr.show_plots(self.ref_path, self.history, v, obstacles)

    def next_step_hint(self) -> str:
        """What the operator can do now, in keys (shown in the Mission panel)."""
        return next_step_hint(
            self.view,
            mission_loaded=self.mission is not None,
            connected=self.session is not None,
            preflight_ok=None if self.preflight is None else self.preflight.ok,
            busy=self.busy,
        )

    # -- event log ----------------------------------------------------------------------------
    def _log(self, source: str, severity: str, text: str) -> None:
        self._show_event(UiEvent(self.view.vehicle_time_s, severity, source, text))

    def _show_event(self, ev: UiEvent) -> None:
        self.events.append(ev)
        for scr in self.screen_stack:
            if isinstance(scr, FlightScreen):
                scr.add_event(ev)
        if ev.severity == "critical":
            self.notify(ev.text, title=ev.source, severity="error", timeout=8)

    # -- operator commands --------------------------------------------------------------------
    def _call(self, job: Job, fn: Callable[[], Any]) -> None:
        """Run a blocking session call on a worker thread, which posts a
        :class:`CommandFinished` with its value or error (handled by
        :meth:`on_command_finished`). An exclusive job (:data:`EXCLUSIVE_JOBS`) is refused while
        another runs."""
        exclusive = job in EXCLUSIVE_JOBS
        if exclusive and self.busy:
            self.notify(f"wait: {self.busy} is still running", severity="warning")
            return
        if exclusive:
            self.busy = job
        self._log("operator", "info", f"{job} ..." if exclusive else str(job))

        def work() -> None:
            try:
                message = CommandFinished(job, result=fn())
            except Exception as exc:  # noqa: BLE001 - reported, not raised
                message = CommandFinished(job, error=exc)
            self.post_message(message)  # thread-safe; False once the app has exited

        # A daemon thread, not a Textual worker: those run in the default executor, which the
        # interpreter joins at exit, so a command still waiting on the vehicle would hang quit.
        threading.Thread(target=work, name=f"gcs-ui {job}", daemon=True).start()

    def _confirm(self, title: str, question: str, then: Callable[[], None]) -> None:
        self.push_screen(ConfirmScreen(title, question), lambda ok: then() if ok else None)

    def _need_session(self, what: str) -> Session | None:
        if self.mission is None:
            self.notify("pick a mission first (m)", severity="warning")
            return None
        if self.session is None:
            self.notify(f"{what}: connect first (c)", severity="warning")
            return None
        return self.session

    def action_connect(self) -> None:
        if self.mission is None:
            self.notify("pick a mission first (m)", severity="warning")
            return
        if self.session is not None and self.view.link in ("connected", "connecting"):
            self.notify("already connected", severity="information")
            return
        if self.session is None:
            self.session = self.session_factory(self.mission)
            self._watched = self.session
            self.view = self.session.view()
            self.session.listen(self.post_message)
        session = self.session

        def connect_and_preflight() -> PreflightInfo:
            session.start()
            return session.preflight()

        self._call(Job.CONNECT, connect_and_preflight)

    def _preflight_done(self, info: PreflightInfo) -> None:
        self.preflight = info  # the runner logs the verdict itself
        self.push_screen(PreflightScreen(info))

    def action_arm(self) -> None:
        s = self._need_session("arm")
        if s is None:
            return
        if self.preflight is None or not self.preflight.ok:
            self.notify("arming is blocked: preflight has not passed", severity="error")
            return
        if self.view.armed:
            self.notify("already armed", severity="information")
            return
        self._confirm(
            "Arm?",
            f"Arm the vehicle for mission {self.mission.name}? Props spin. Take off (t) "
            "soon after: PX4 and ArduPilot disarm again after ~10 s on the ground.",
            lambda: self._call(Job.ARM, s.arm),
        )

    def action_takeoff(self) -> None:
        s = self._need_session("take off")
        if s is None:
            return
        if self.view.landed == "IN_AIR" or self.view.phase in AIRBORNE_PHASES:
            self.notify("already airborne", severity="information")
            return
        if not self.view.armed and (self.preflight is None or not self.preflight.ok):
            self.notify("take off is blocked: preflight has not passed", severity="error")
            return
        alt = self.mission.vehicle.takeoff_altitude

        def arm_and_takeoff() -> None:
            # PX4 (COM_DISARM_PRFLT) and ArduPilot disarm on their own if no take-off follows,
            # so take off arms first when needed, on the worker, right before climbing
            if not s.view().armed:
                s.arm()
            s.takeoff()

        what = "Take off" if self.view.armed else "Arm and take off"
        self._confirm(
            f"{what}?",
            f"{what} to {alt:.1f} m above home (offboard climb, then Hold)?",
            lambda: self._call(Job.TAKEOFF, arm_and_takeoff),
        )

    def action_start_mission(self) -> None:
        s = self._need_session("start")
        if s is None:
            return
        if self.view.phase not in ("ready", "hold"):
            self.notify(
                f"start: take off first (t); phase is {self.view.phase}", severity="warning"
            )
            return
        self._confirm(
            "Start mission?",
            f"Start NMPC tracking of {self.mission.name} "
            f"({self.mission.plan.track_duration_s:.0f} s of reference, then hold "
            f"{self.mission.plan.hold_s:.0f} s{', then land' if self.mission.plan.land else ''})?",
            lambda: self._call(Job.MISSION, s.start_mission),
        )

    def _mission_done(self, outcome: str) -> None:
        self._log("mission", "info" if outcome == "completed" else "warning", f"mission {outcome}")
        if outcome == "completed" and self.mission.plan.land and self.session is not None:
            self._log("mission", "info", "plan.land: landing")
            self._call(Job.LAND, self.session.land)

    def action_pause_resume(self) -> None:
        s = self._need_session("pause")
        if s is None:
            return
        phase = self.view.phase
        if phase == "paused":
            self._call(Job.RESUME, s.resume)
        elif phase in ("tracking", "prestream", "takeoff"):
            self._call(Job.PAUSE, s.pause)
        else:
            self.notify(f"nothing to pause or resume (phase {phase})", severity="warning")

    def action_land(self) -> None:
        s = self._need_session("land")
        if s is None:
            return
        if not self.view.armed and self.view.landed == "ON_GROUND":
            self.notify("already on the ground, disarmed", severity="information")
            return
        self._call(Job.LAND, s.land)

    def action_abort(self) -> None:
        s = self._need_session("abort")
        if s is None:
            return
        if not self.view.armed and self.view.landed == "ON_GROUND":
            self.notify("nothing to abort: on the ground, disarmed", severity="information")
            return
        self._call(Job.ABORT, s.abort)

    def action_pick_mission(self) -> None:
        if self.view.armed:
            self.notify("land and disarm before changing the mission", severity="warning")
            return
        self._open_picker(self.mission.path if self.mission else None)

    def action_help(self) -> None:
        self.push_screen(HelpScreen())

    def get_system_commands(self, screen: Screen) -> Iterable[SystemCommand]:
        yield from super().get_system_commands(screen)
        for action, key, label, help_text in OPERATOR_COMMANDS:
            yield SystemCommand(f"{label} ({key})", help_text, getattr(self, f"action_{action}"))
        yield SystemCommand("Missions (m)", "Pick another mission", self.action_pick_mission)
        yield SystemCommand("Keys and panels (?)", "Show the help screen", self.action_help)

    # -- quitting -----------------------------------------------------------------------------
    async def action_quit(self) -> None:
        """Quit; while flying, ask first what the vehicle should do (land / hold / cancel)."""
        if self.quitting:
            return
        if self.session is not None and self.view.flying:
            owns = bool(getattr(self.session, "owns_vehicle", False))
            self.push_screen(QuitScreen(owns), self._quit_choice)
            return
        self.quitting = True
        self.exit()

    def _quit_choice(self, choice: QuitChoice | None) -> None:
        s = self.session
        if choice not in (QuitChoice.LAND, QuitChoice.HOLD) or s is None:
            return
        self.quitting = True
        if choice == QuitChoice.LAND:
            self.notify("landing; the ground station quits when the vehicle is down", timeout=10)
            self._call(Job.LAND_AND_QUIT, lambda: s.land_and_release(wait_landed_s=60.0))
        else:  # exits once done; if it fails, the operator decides again (_follow_up)
            self._call(Job.HOLD_AND_QUIT, s.hold_and_release)

    def _terminated(self, sig: signal.Signals) -> None:
        """SIGTERM/SIGHUP: leave the vehicle safe first (Hold if setpoints were streaming,
        bundled mock stopped), then exit. With the terminal gone (SIGHUP) Textual's own
        shutdown can block on the dead tty, so a watchdog ends the process after a grace time
        (everything that matters is done by then)."""
        self.quitting = True
        code = 128 + int(sig)
        self._close_session()
        threading.Thread(
            target=_exit_after, args=(EXIT_GRACE_S, code), name="gcs-exit-watchdog", daemon=True
        ).start()
        self.exit(return_code=code, message=f"gcs fly: {signal.Signals(sig).name}")

    def _close_session(self) -> None:
        if self.session is not None:
            session, self.session = self.session, None
            session.close()

    def on_unmount(self) -> None:
        try:
            self._close_session()
        finally:
            self._web_stack.close()  # after the session: the pages get its last state


#: After SIGTERM/SIGHUP and the vehicle-side clean-up, the process ends within this time (s).
EXIT_GRACE_S = 5.0


def _exit_after(seconds: float, code: int) -> None:
    time.sleep(seconds)
    os._exit(code)


def run_app(
    mission_path: Path | None,
    connect_url: str | None,
    signing_key: Path | None,
    speed: float,
    missions_dir: Path,
    mock_options: dict[str, str] | None = None,
    web: Any = None,
) -> int:
    """Run the ground station in this terminal until the operator quits; the exit code.
    ``mock_options``: sitl-mock options for the bundled mock (none with ``connect_url``);
    ``web``: the web view's checked options (see :class:`GroundStationApp`)."""
    app = GroundStationApp(
        mission_path=mission_path,
        connect_url=connect_url,
        signing_key=signing_key,
        speed=speed,
        missions_dir=missions_dir,
        mock_options=mock_options,
        web=web,
    )
    app.run()
    return int(app.return_code or 0)
