"""The child-process side of a TUI flight: :class:`LocalSession`, the runner's
:class:`gcs.engine.FlightSession` (control thread, flight record, safety monitor: the same code
path as headless ``gcs run``) and, without ``--connect``, the bundled sitl-mock process, for one
mission. :mod:`gcs.tui.child` serves one of these to the UI over the command table
:data:`gcs.tui.session_config.COMMANDS`.

Every operator method blocks (it waits for ACKs / mode confirmation) and runs on a thread of its
own in the child; outcomes are the method's value or a :class:`CommandRefused`.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from typing import Any

from gcs.bundled_mock import bundled_mock
from gcs.engine import FlightSession, JobInterrupted, SessionError
from gcs.events import EventKind
from gcs.link import LinkError, load_signing_key
from gcs.tui.protocol import CommandInterrupted, CommandRefused
from gcs.tui.session_config import PreflightInfo, SessionBase
from gcs.tui.view import STREAMING_PHASES, UiEvent

__all__ = ["LocalSession"]


class LocalSession(SessionBase):
    """Bundled mock (optional) + :class:`gcs.engine.FlightSession` for one mission, in this
    process (see :class:`SessionConfig` for the arguments). :class:`SessionAdapter` runs one of
    these in a child process; it implements every command of :data:`COMMANDS`.

    Without ``url`` the mock is started through the bundled-mock launcher (the one
    ``gcs run`` uses) and the session connects to it.
    """

    def _init_state(self) -> None:
        self._session: FlightSession | None = None
        self._stack = contextlib.ExitStack()
        self._lock = threading.Lock()
        self._closed = False
        self._early: list[UiEvent] = []
        self._mock_pid: int | None = None
        self._report: Any = None  # the last PreflightReport
        self._outcome: str | None = None  # the last start_mission outcome

    # -- life cycle ---------------------------------------------------------------------------
    def start(self) -> None:
        """Start the mock if needed, create the FlightSession and connect (blocking)."""
        with self._lock:
            if self._closed:
                raise CommandRefused("session is closed")
            if self._session is None:
                self._session = self._open_session()
            session = self._session
        self._wrap(session.connect)

    def _open_session(self) -> FlightSession:
        """The FlightSession (not connected yet) for the configured vehicle: the signing key
        loaded, the bundled mock started first when there is no URL; CommandRefused if either
        fails."""
        key = None
        if self.signing_key is not None:
            try:
                key = load_signing_key(self.signing_key)
            except LinkError as exc:
                raise CommandRefused(str(exc)) from None
        url = self.config.url if self.config.url is not None else self._start_mock()
        session = FlightSession(self.mission, url, self.run_dir, signing_key=key,
                                time_scale=self.speed)
        self._early.append(UiEvent(None, "info", "gcs", f"flight record: {self.run_dir}"))
        return session

    def _start_mock(self) -> str:
        """Start the bundled sitl-mock (stopped by :meth:`close`); its GCS link URL."""
        try:
            mock = self._stack.enter_context(
                bundled_mock(
                    self.config.mission_path,
                    self.speed,
                    self.signing_key,
                    self.run_dir / "mock",
                    dict(self.config.mock_options),
                )
            )
        except Exception as exc:  # noqa: BLE001 - MockStartError, OSError, ...
            raise CommandRefused(f"bundled sitl-mock did not start: {exc}") from None
        self._mock_pid = mock.pid
        self.url = f"mock pid {mock.pid}"
        self._early.append(
            UiEvent(
                None,
                "info",
                "gcs",
                f"bundled sitl-mock started: pid {mock.pid}, "
                f"GCS link {mock.gcs_url}, monitor link {mock.monitor_url}"
                + "".join(f", {k}={v}" for k, v in self.config.mock_options),
            )
        )
        return str(mock.gcs_url)

    def close(self) -> None:
        """Stop the session (a flying vehicle is left in a failsafe mode), then the mock."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            session = self._session
        if session is not None:
            try:
                snap = session.snapshot()
                streaming = snap.phase in STREAMING_PHASES
                if snap.armed and snap.landed_state != "ON_GROUND" and streaming:
                    session.pause()  # Hold (PX4 AUTO.LOITER, ArduPilot BRAKE) before the stream
                    hold = snap.hold_mode  # stops
                    _wait(lambda: session.snapshot().mode == hold, 3.0)
            finally:
                try:
                    self._write_summary(session)
                finally:
                    session.close()
        self._stack.close()

    def _write_summary(self, session: Any) -> None:
        """summary.json for the run directory through the runner's own summary (the same
        fields and within-limits verdict as a headless run), if nobody wrote one yet; with
        no mission flown, result ``failed`` and why (the preflight's failures)."""
        if getattr(session.record, "summary_written", False):
            return
        snap = session.snapshot()
        if self._outcome is None:  # no mission flown: still say what happened and came in
            rep = self._report
            why = (
                "preflight failed: " + rep.failures()
                if rep is not None and not rep.ok
                else "no mission flown"
            )
            session.write_summary("failed", f"{why} (gcs fly)", rep, ui="gcs fly")
            return
        if self._outcome == "completed":
            result, reason = "completed", "mission flown (gcs fly)"
        else:
            result = "aborted"
            reason = snap.reason or f"mission ended: {self._outcome} (gcs fly)"
        session.write_summary(result, reason, self._report, ui="gcs fly")

    @staticmethod
    def _wrap(fn: Any) -> Any:
        try:
            return fn()
        except JobInterrupted as exc:
            raise CommandInterrupted(str(exc), exc.by_operator) from None
        except (SessionError, LinkError) as exc:
            raise CommandRefused(str(exc)) from None

    def _require(self) -> Any:
        if self._session is None:
            raise CommandRefused("not connected: press c first")
        return self._session

    # -- operator commands (blocking; call from a worker thread) ------------------------------
    def preflight(self) -> PreflightInfo:
        report = self._wrap(self._require().preflight)
        self._report = report
        failed = [c for c in report.checks if c.blocking and not c.ok]
        if report.ok:
            headline = "PASSED"
        else:
            headline = "FAILED: " + "; ".join(f"{c.name}: {c.detail}" for c in failed)
        if report.theorem_margin is not None:  # short: the Mission panel shows it on one line
            verdict = "holds" if report.theorem_satisfied else "not certified"
            headline += f", Theorem 1 {verdict} ({report.theorem_margin:+.2f})"
        return PreflightInfo(report.ok, headline, report.lines(), report.theorem_margin)

    def arm(self) -> None:
        self._wrap(self._require().arm)

    def takeoff(self) -> None:
        self._wrap(self._require().takeoff)

    def start_mission(self) -> str:
        """Blocks for the whole mission; returns the runner's outcome ('completed', ...)."""
        self._outcome = "started"
        self._outcome = str(self._wrap(self._require().start_mission))
        return self._outcome

    def pause(self) -> None:
        self._wrap(self._require().pause)

    def resume(self) -> None:
        self._wrap(self._require().resume)

    def land(self) -> None:
        self._wrap(self._require().land)

    def abort(self) -> None:
        self._wrap(self._require().abort)

    def hold_and_release(self) -> None:
        """Put the vehicle in Hold (its autopilot's own position hold: PX4 AUTO.LOITER,
        ArduPilot BRAKE), confirmed from its HEARTBEAT, so the ground station can go; raises
        CommandRefused if not confirmed."""
        s = self._require()
        snap = s.snapshot()
        if snap.mode not in (snap.hold_mode, snap.land_mode):
            s.pause()
            if not _wait(lambda: s.snapshot().mode == snap.hold_mode, 5.0):
                raise CommandRefused(f"Hold not confirmed (vehicle reports {s.snapshot().mode})")

    def land_and_release(self, wait_landed_s: float) -> None:
        """Land (the autopilot's land mode: PX4 AUTO.LAND, ArduPilot LAND, confirmed). With the
        bundled mock (which stops with us) also wait until it is on the ground and disarmed, at
        most ``wait_landed_s`` wall seconds."""
        s = self._require()
        land = s.snapshot().land_mode
        if s.snapshot().mode != land:
            # land() interrupts a running job at once, else it waits for the touchdown: run it
            # aside and confirm the mode here
            threading.Thread(target=_quietly(s.land), name="gcs-quit-land", daemon=True).start()
        # a landing that is not straight down first flies its route to a free column
        routing = lambda: getattr(s.paths, "flying_route", None) is not None  # noqa: E731
        _wait(lambda: s.snapshot().mode == land or routing(), 10.0)
        if routing():
            _wait(lambda: s.snapshot().mode == land, wait_landed_s)
        if s.snapshot().mode != land:
            raise CommandRefused(f"{land} not confirmed (vehicle reports {s.snapshot().mode})")
        if self.owns_vehicle and not _wait(
            lambda: (snap := s.snapshot()).landed_state == "ON_GROUND" and not snap.armed,
            wait_landed_s,
        ):
            raise CommandRefused("not landed in time")

    # -- polled by the child's pump -----------------------------------------------------------
    def drain_events(self) -> list[UiEvent]:
        out, self._early = self._early, []
        s = self._session
        if s is None:
            return out
        while True:
            try:
                ev = s.events.get_nowait()
            except queue.Empty:
                return out
            if ev.kind in _QUIET_EVENTS:
                continue
            out.append(UiEvent(ev.t_vehicle_s, ev.severity, _source(ev.kind), ev.message))


#: Event kinds too frequent or redundant for the log (the panels show them).
_QUIET_EVENTS = (EventKind.SAFETY_FALLBACK,)


def _source(kind: str) -> str:
    """Event-log source column (<= 9 characters) for a runner event kind."""
    if kind.startswith("safety."):
        return "safety"
    named = {
        "statustext": "vehicle",
        "landed_state": "landed",
        "offboard": "mode",
        "left_offboard": "mode",
        "link_lost": "link",
        "link_regained": "link",
        "connected": "link",
        "vehicle_reboot": "link",
        "armed": "arming",
        "disarmed": "arming",
        "operator_abort": "operator",
        "telemetry_lost": "link",
    }
    return named.get(kind, kind)[:9]


def _quietly(fn: Any) -> Any:
    """``fn`` with its exceptions swallowed (for fire-and-forget threads; outcomes are seen in
    the snapshot and the event queue)."""

    def run() -> None:
        with contextlib.suppress(Exception):
            fn()

    return run


def _wait(pred: Any, timeout_s: float, poll_s: float = 0.05) -> bool:
    """Poll ``pred()`` until true or ``timeout_s`` wall seconds pass."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll_s)
    return bool(pred())


