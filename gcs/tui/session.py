"""The TUI's only door to the vehicle: :class:`SessionAdapter` wraps the runner's FlightSession
(which owns the control thread, the flight record and the safety monitor — the same code path
as headless ``gcs run``) and, without ``--connect``, the bundled sitl-mock process.

Every operator method blocks (it waits for ACKs / mode confirmation) and is meant to be called
from a worker thread, never from the UI thread. :meth:`SessionAdapter.view` and
:meth:`SessionAdapter.drain_events` are cheap copies and may be called from the UI thread.
"""

from __future__ import annotations

import contextlib
import math
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from gcs.tui.view import FlightView, UiEvent


class CommandRefused(RuntimeError):
    """An operator command was not carried out; ``str()`` is one line for the operator."""


@dataclass(frozen=True)
class PreflightInfo:
    """Preflight verdict: ``ok`` (arming allowed), one headline, detail lines, Theorem 1 margin."""

    ok: bool
    headline: str
    lines: list[str] = field(default_factory=list)
    theorem_margin: float | None = None


class Session(Protocol):
    """What the app needs from a session (implemented by :class:`SessionAdapter`)."""

    url: str
    owns_vehicle: bool

    def start(self) -> None: ...
    def preflight(self) -> PreflightInfo: ...
    def arm(self) -> None: ...
    def takeoff(self) -> None: ...
    def start_mission(self) -> str: ...
    def pause(self) -> None: ...
    def resume(self) -> None: ...
    def land(self) -> None: ...
    def abort(self) -> None: ...
    def hold_and_release(self) -> None: ...
    def land_and_release(self, wait_landed_s: float) -> None: ...
    def view(self) -> FlightView: ...
    def drain_events(self) -> list[UiEvent]: ...
    def close(self) -> None: ...


class SessionAdapter:
    """Bundled mock (optional) + :class:`gcs.runner.FlightSession` for one mission.

    ``url`` None: start the bundled mock with the mission's vehicle, ``speed`` times real time,
    through :func:`gcs.run_cmd.bundled_mock` (the launcher ``gcs run`` uses) and connect to it;
    else connect to ``url`` (PX4 SITL or a real vehicle). The flight record goes to ``run_dir``
    (default ``runs/<UTC>_<mission>``), the mock's log to ``run_dir/mock``.
    """

    def __init__(
        self,
        mission: Any,
        url: str | None = None,
        signing_key: Path | None = None,
        speed: float = 1.0,
        run_dir: Path | None = None,
    ) -> None:
        from gcs.record import default_run_dir

        self.mission = mission
        self.owns_vehicle = url is None
        self._url = url
        self.url = url or "bundled sitl-mock"
        self.signing_key = signing_key
        self.speed = float(speed)
        self.run_dir = Path(run_dir) if run_dir is not None else default_run_dir(mission.name)
        self._session: Any = None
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
        from gcs.link import LinkError, load_signing_key
        from gcs.runner import FlightSession

        with self._lock:
            if self._closed:
                raise CommandRefused("session is closed")
            if self._session is not None:
                session = self._session
            else:
                key = None
                if self.signing_key is not None:
                    try:
                        key = load_signing_key(self.signing_key)
                    except LinkError as exc:
                        raise CommandRefused(str(exc)) from None
                url = self._url
                if url is None:
                    from gcs.run_cmd import bundled_mock

                    try:
                        mock = self._stack.enter_context(
                            bundled_mock(
                                Path(self.mission.path).resolve(),
                                self.speed,
                                self.signing_key,
                                self.run_dir / "mock",
                            )
                        )
                    except Exception as exc:  # noqa: BLE001 - MockStartError, OSError, ...
                        raise CommandRefused(f"bundled sitl-mock did not start: {exc}") from None
                    url = mock.gcs_url
                    self._mock_pid = mock.pid
                    self.url = f"mock pid {mock.pid}"
                    self._early.append(
                        UiEvent(
                            None,
                            "info",
                            "gcs",
                            f"bundled sitl-mock started: pid {mock.pid}, "
                            f"GCS link {url}, monitor link {mock.monitor_url}",
                        )
                    )
                session = FlightSession(
                    self.mission,
                    url,
                    self.run_dir,
                    signing_key=key,
                    time_scale=self.speed,
                )
                self._session = session
                self._early.append(UiEvent(None, "info", "gcs", f"flight record: {self.run_dir}"))
        self._wrap(session.connect)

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
                if snap.armed and snap.landed_state != "ON_GROUND" and snap.phase in _STREAMING:
                    session.pause()  # Hold (AUTO.LOITER) before the setpoint stream stops
                    _wait(lambda: session.snapshot().mode == "AUTO.LOITER", 3.0)
            finally:
                try:
                    self._write_summary(session)
                finally:
                    session.close()
        self._stack.close()

    def _write_summary(self, session: Any) -> None:
        """summary.json for the run directory through the runner's own summary (the same
        fields and within-limits verdict as a headless run), if a mission was started and
        nobody wrote one yet."""
        if self._outcome is None or getattr(session.record, "summary_written", False):
            return
        snap = session.snapshot()
        if self._outcome == "completed":
            result, reason = "completed", "mission flown (gcs fly)"
        else:
            result = "aborted"
            reason = snap.reason or f"mission ended: {self._outcome} (gcs fly)"
        session.write_summary(result, reason, self._report, ui="gcs fly")

    @staticmethod
    def _wrap(fn: Any) -> Any:
        from gcs.link import LinkError
        from gcs.runner import SessionError

        try:
            return fn()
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
        if report.theorem_margin is not None:
            verdict = "holds" if report.theorem_satisfied else "NOT met"
            headline += f" (Theorem 1 {verdict}, margin {report.theorem_margin:+.3f})"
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
        """Put the vehicle in Hold (AUTO.LOITER, its own position hold), confirmed from its
        HEARTBEAT, so the ground station can go; raises CommandRefused if not confirmed."""
        s = self._require()
        snap = s.snapshot()
        if snap.mode not in ("AUTO.LOITER", "AUTO.LAND"):
            s.pause()
            if not _wait(lambda: s.snapshot().mode == "AUTO.LOITER", 5.0):
                raise CommandRefused(f"Hold not confirmed (vehicle reports {s.snapshot().mode})")

    def land_and_release(self, wait_landed_s: float) -> None:
        """Land (AUTO.LAND, confirmed). With the bundled mock (which stops with us) also wait
        until it is on the ground and disarmed, at most ``wait_landed_s`` wall seconds."""
        s = self._require()
        if s.snapshot().mode != "AUTO.LAND":
            # land() interrupts a running job at once, else it waits for the touchdown: run it
            # aside and confirm the mode here
            threading.Thread(target=_quietly(s.land), name="gcs-quit-land", daemon=True).start()
        if not _wait(lambda: s.snapshot().mode == "AUTO.LAND", 10.0):
            raise CommandRefused(f"AUTO.LAND not confirmed (vehicle reports {s.snapshot().mode})")
        if self.owns_vehicle and not _wait(
            lambda: (snap := s.snapshot()).landed_state == "ON_GROUND" and not snap.armed,
            wait_landed_s,
        ):
            raise CommandRefused("not landed in time")

    # -- polled from the UI thread ------------------------------------------------------------
    def view(self) -> FlightView:
        s = self._session
        if s is None:
            return FlightView(
                link="connecting" if not self._closed else "disconnected",
                url=self.url,
                u_max=np.asarray(self.mission.vehicle.model.u_max),
            )
        return view_from_snapshot(s.snapshot(), self.mission, self.url)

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


#: Runner phases in which the session streams setpoints (quitting there must switch to Hold).
_STREAMING = ("takeoff", "prestream", "tracking")
#: Event kinds too frequent or redundant for the log (the panels show them).
_QUIET_EVENTS = ("safety.fallback",)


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


def view_from_snapshot(snap: Any, mission: Any, url: str) -> FlightView:
    """Runner :class:`gcs.runner.SessionSnapshot` -> :class:`FlightView` (ENU, deg, s)."""
    from controller import frames

    pos = None if snap.position_enu is None else np.asarray(snap.position_enu, float)
    vel_world = None
    if snap.velocity_body is not None and snap.yaw_rad is not None:
        vel_world = frames.body_to_world_enu(np.asarray(snap.velocity_body, float), snap.yaw_rad)
    step = snap.last_step
    predicted = None if step is None else np.asarray(step.predicted_states, float)
    iterations = None if step is None else int(step.iterations)
    ref_pos = None
    if snap.phase in ("tracking", "paused"):
        ref_pos = np.asarray(mission.reference.sample(snap.elapsed_s).eta[:3], float)
    return FlightView(
        link=snap.link_status,
        url=url,
        heartbeat_age_s=snap.heartbeat_age_s,
        autopilot=snap.autopilot,
        mode=snap.mode,
        armed=snap.armed,
        landed=snap.landed_state,
        battery_v=snap.battery_voltage_v,
        battery_pct=snap.battery_remaining_pct,
        position=pos,
        velocity=vel_world,
        yaw_deg=None if snap.yaw_rad is None else math.degrees(snap.yaw_rad),
        vehicle_time_s=snap.vehicle_time_s,
        phase=snap.phase,
        progress=snap.progress,
        elapsed_s=snap.elapsed_s,
        remaining_s=snap.remaining_s,
        reference_position=ref_pos,
        u=None if snap.last_u_sent is None else np.asarray(snap.last_u_sent, float),
        streaming=snap.phase in _STREAMING and snap.mode == "OFFBOARD",
        u_max=np.asarray(mission.vehicle.model.u_max, float),
        predicted=predicted,
        steps=snap.steps,
        solve_ms_median=snap.solve_ms_median,
        solve_ms_p99=snap.solve_ms_p99,
        iterations=iterations,
        fallbacks=snap.fallbacks,
        lyapunov_v=snap.V,
        margin=snap.margin,
        missed_periods=snap.missed_periods,
        safety_counts=dict(snap.safety_counts),
    )
