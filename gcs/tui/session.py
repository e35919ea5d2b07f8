"""The TUI's only door to the vehicle: :class:`SessionAdapter`, a thin proxy to a child process
that runs :class:`LocalSession` — the runner's FlightSession (control thread, flight record,
safety monitor: the same code path as headless ``gcs run``) and, without ``--connect``, the
bundled sitl-mock process. The control loop thus never shares a GIL with the screen.

Every operator method blocks (it waits for ACKs / mode confirmation) and is meant to be called
from a worker thread, never from the UI thread. :meth:`SessionAdapter.view` and
:meth:`SessionAdapter.drain_events` are cheap copies and may be called from the UI thread.
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import subprocess
import sys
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


class LocalSession:
    """Bundled mock (optional) + :class:`gcs.engine.FlightSession` for one mission, in this
    process. :class:`SessionAdapter` runs one of these in a child process.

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
        from gcs.engine import FlightSession
        from gcs.link import LinkError, load_signing_key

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
        from gcs.engine import SessionError
        from gcs.link import LinkError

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
    """Runner :class:`gcs.engine.SessionSnapshot` -> :class:`FlightView` (ENU, deg, s)."""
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


# ============================================================================ child process
#: Snapshots the child pushes per second (the UI polls at 4 Hz; the parent keeps the latest).
SNAPSHOT_HZ = 10.0
#: Wall seconds the parent waits for the child to close (Hold, summary, mock stopped) and exit.
CLOSE_TIMEOUT_S = 30.0


class SessionAdapter:
    """The TUI's session: a thin proxy to a :class:`LocalSession` (FlightSession + bundled
    mock) in a child process, so that rendering in the UI process can never hold the GIL the
    control loop needs ("a slow terminal or a busy redraw cannot delay setpoints").

    The child (``python -m gcs.tui.child``, a socket pair speaking pickle through
    :class:`multiprocessing.connection.Connection`) is started by :meth:`start`. Every operator
    method is sent to it over a pipe and runs there on its own thread; the result, or the
    exception (:class:`CommandRefused`), comes back. The child pushes its snapshot
    ``SNAPSHOT_HZ`` times a second and its events as they come; :meth:`view` builds the view
    from the latest snapshot. The child exits after :meth:`close`, on SIGTERM/SIGHUP, and
    when this process dies (its pipe closes or its parent pid changes) — each time switching
    a vehicle it streams setpoints to into Hold first and stopping the bundled mock.
    Same arguments and public behaviour as :class:`LocalSession`.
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
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._proc: Any = None
        self._conn: Any = None
        self._closed = False
        self._child_gone = threading.Event()
        self._snap: Any = None
        self._events: list[UiEvent] = []
        self._pending: dict[int, tuple[threading.Event, list[Any]]] = {}
        self._next_id = 0

    # -- child process ------------------------------------------------------------------------
    def _ensure_child(self) -> None:
        import json
        import socket
        from multiprocessing.connection import Connection

        with self._lock:
            if self._closed:
                raise CommandRefused("session is closed")
            if self._proc is not None:
                if self._child_gone.is_set():
                    raise CommandRefused("the flight session process has ended")
                return
            args = {
                "mission_path": str(Path(self.mission.path).resolve()),
                "url": self._url,
                "signing_key": None if self.signing_key is None else str(self.signing_key),
                "speed": self.speed,
                "run_dir": str(Path(self.run_dir).resolve()),
                "parent_pid": os.getpid(),
            }
            ours, theirs = socket.socketpair()
            self.run_dir.mkdir(parents=True, exist_ok=True)
            try:
                # the terminal belongs to the UI: the child's output goes to the record
                with open(self.run_dir / "session.log", "ab") as log:
                    proc = subprocess.Popen(
                        [
                            sys.executable,
                            "-m",
                            "gcs.tui.child",
                            str(theirs.fileno()),
                            json.dumps(args),
                        ],
                        pass_fds=(theirs.fileno(),),
                        stdin=subprocess.DEVNULL,
                        stdout=log,
                        stderr=log,
                    )
            except OSError as exc:
                ours.close()
                raise CommandRefused(f"flight session process did not start: {exc}") from None
            finally:
                theirs.close()  # ours closed: the child's exit is EOF here
            self._proc, self._conn = proc, Connection(ours.detach())
            threading.Thread(target=self._receive, name="gcs-session-rx", daemon=True).start()

    def _receive(self) -> None:
        conn = self._conn
        try:
            while True:
                msg = conn.recv()
                kind = msg[0]
                if kind == "snap":
                    self._snap, self.url = msg[1], msg[2]  # keep only the latest
                elif kind == "events":
                    with self._lock:
                        self._events.extend(msg[1])
                elif kind == "result":
                    _, rid, ok, value = msg
                    with self._lock:
                        slot = self._pending.pop(rid, None)
                    if slot is not None:
                        slot[1].extend((ok, value))
                        slot[0].set()
        except (EOFError, OSError):
            pass
        except Exception as exc:  # noqa: BLE001 - an undecodable message: say so, stop
            with self._lock:
                self._events.append(UiEvent(None, "critical", "gcs", f"session pipe: {exc!r}"))
        finally:
            self._child_gone.set()
            with self._lock:
                pending, self._pending = self._pending, {}
            for done, out in pending.values():
                out.extend((False, CommandRefused("the flight session process has ended")))
                done.set()

    def _command(self, name: str, *args: Any, timeout_s: float | None = None) -> Any:
        """Run ``LocalSession.<name>(*args)`` in the child; its result, or raise its error."""
        self._ensure_child()
        done, out = threading.Event(), []
        with self._lock:
            self._next_id += 1
            rid = self._next_id
            self._pending[rid] = (done, out)
        try:
            with self._send_lock:
                self._conn.send(("call", rid, name, args))
        except (OSError, EOFError, ValueError):
            with self._lock:
                self._pending.pop(rid, None)
            raise CommandRefused("the flight session process has ended") from None
        if not done.wait(timeout_s):
            with self._lock:
                self._pending.pop(rid, None)
            raise CommandRefused(f"{name}: no answer from the flight session in {timeout_s} s")
        ok, value = out
        if ok:
            return value
        raise value

    # -- life cycle ---------------------------------------------------------------------------
    def start(self) -> None:
        """Start the child (mock if needed, FlightSession) and connect (blocking)."""
        self._command("start")

    def close(self) -> None:
        """Close the child's session (a streaming vehicle is put in Hold first, the summary
        written, the mock stopped) and wait for the child to exit."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            proc = self._proc
        if proc is None:
            return
        if not self._child_gone.is_set():
            with contextlib.suppress(CommandRefused):
                self._command_closed("close", CLOSE_TIMEOUT_S)
        for stop in (None, proc.terminate, proc.kill):  # a hung child: SIGTERM cleans up too
            if stop is not None:
                with contextlib.suppress(OSError):
                    stop()
            try:
                proc.wait(CLOSE_TIMEOUT_S if stop is None else 10.0)
                break
            except subprocess.TimeoutExpired:
                continue
        with contextlib.suppress(OSError):
            self._conn.close()

    def _command_closed(self, name: str, timeout_s: float) -> None:
        """:meth:`_command` for a closed adapter (no new child)."""
        done, out = threading.Event(), []
        with self._lock:
            self._next_id += 1
            rid = self._next_id
            self._pending[rid] = (done, out)
        try:
            with self._send_lock:
                self._conn.send(("call", rid, name, ()))
        except (OSError, EOFError, ValueError):
            return
        done.wait(timeout_s)

    # -- operator commands (blocking; call from a worker thread) ------------------------------
    def preflight(self) -> PreflightInfo:
        return self._command("preflight")

    def arm(self) -> None:
        self._command("arm")

    def takeoff(self) -> None:
        self._command("takeoff")

    def start_mission(self) -> str:
        """Blocks for the whole mission; returns the runner's outcome ('completed', ...)."""
        return self._command("start_mission")

    def pause(self) -> None:
        self._command("pause")

    def resume(self) -> None:
        self._command("resume")

    def land(self) -> None:
        self._command("land")

    def abort(self) -> None:
        self._command("abort")

    def hold_and_release(self) -> None:
        """Hold (AUTO.LOITER) confirmed, so the ground station can go (CommandRefused if not)."""
        self._command("hold_and_release")

    def land_and_release(self, wait_landed_s: float) -> None:
        """AUTO.LAND confirmed; with the bundled mock also landed and disarmed in time."""
        self._command("land_and_release", wait_landed_s)

    # -- polled from the UI thread ------------------------------------------------------------
    def view(self) -> FlightView:
        snap = self._snap
        if snap is None:
            return FlightView(
                link="connecting" if not self._closed else "disconnected",
                url=self.url,
                u_max=np.asarray(self.mission.vehicle.model.u_max),
            )
        return view_from_snapshot(snap, self.mission, self.url)

    def drain_events(self) -> list[UiEvent]:
        with self._lock:
            out, self._events = self._events, []
        return out


def serve_child(conn: Any, args: dict[str, Any]) -> None:
    """The flight session process: one :class:`LocalSession`, driven over ``conn``."""
    import signal

    from gcs.mission import load_mission

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the UI's; we end with it
    run_dir = Path(args["run_dir"])
    send_lock = threading.Lock()
    stop = threading.Event()

    def send(msg: Any) -> None:
        try:
            with send_lock:
                conn.send(msg)
        except (OSError, EOFError, ValueError):  # the parent is gone: leave the vehicle safe
            begin_shutdown()
        except Exception as exc:  # noqa: BLE001 - unpicklable payload: say so instead
            with contextlib.suppress(Exception), send_lock:
                conn.send(("events", [UiEvent(None, "warning", "gcs", f"pipe: {exc!r}")]))

    def send_snap() -> None:
        """The session's snapshot now (taken under the send lock: never overtaken by an older
        one)."""
        s = local._session
        if s is None:
            return
        try:
            with send_lock:
                conn.send(("snap", s.snapshot(), local.url))
        except (OSError, EOFError, ValueError):
            begin_shutdown()
        except Exception:  # noqa: BLE001, S110 - a snapshot that cannot be made: skip it
            pass

    mission = load_mission(args["mission_path"])
    key = args["signing_key"]
    local = LocalSession(
        mission,
        url=args["url"],
        signing_key=None if key is None else Path(key),
        speed=args["speed"],
        run_dir=run_dir,
    )
    closing = threading.Lock()

    def shutdown() -> None:
        """Hold if streaming, summary, session closed, mock stopped (once)."""
        with closing:
            with contextlib.suppress(Exception):
                local.close()
            stop.set()

    shutting = threading.Event()

    def begin_shutdown() -> None:
        """:func:`shutdown` on a thread of its own (from a signal handler, a failed send)."""
        if not shutting.is_set():
            shutting.set()
            threading.Thread(target=shutdown, name="gcs-shutdown", daemon=True).start()

    def on_signal(signum: int, _frame: Any) -> None:  # SIGTERM / SIGHUP
        begin_shutdown()

    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, on_signal)

    close_asked, close_answered = threading.Event(), threading.Event()

    def run(rid: int, name: str, call_args: tuple[Any, ...]) -> None:
        try:
            if name == "close":
                close_asked.set()
                shutdown()
                value: Any = None
            else:
                value = getattr(local, name)(*call_args)
            reply: Any = ("result", rid, True, value)
        except BaseException as exc:  # noqa: BLE001 - every failure goes to the caller
            if not isinstance(exc, CommandRefused):
                exc = CommandRefused(f"{name}: {type(exc).__name__}: {exc}")
            reply = ("result", rid, False, exc)
        send_snap()  # the caller sees the state the command left
        send(reply)
        if name == "close":
            close_answered.set()

    def pump() -> None:
        """Latest snapshot at SNAPSHOT_HZ, events as they come; watches the parent pid."""
        period = 1.0 / SNAPSHOT_HZ
        while not stop.is_set():
            t0 = time.monotonic()
            if os.getppid() != args["parent_pid"]:
                begin_shutdown()
            events = local.drain_events()
            if events:
                send(("events", events))
            send_snap()
            stop.wait(max(0.0, period - (time.monotonic() - t0)))

    def receive() -> None:
        while not stop.is_set():
            try:
                msg = conn.recv()
            except (EOFError, OSError):  # the parent died: leave the vehicle safe
                shutdown()
                return
            if msg[0] == "call":
                _, rid, name, call_args = msg
                threading.Thread(
                    target=run, args=(rid, name, call_args), name=f"gcs-cmd-{name}", daemon=True
                ).start()

    threading.Thread(target=receive, name="gcs-session-rx", daemon=True).start()
    threading.Thread(target=pump, name="gcs-session-tx", daemon=True).start()
    while not stop.wait(0.5):
        pass
    with closing:  # a close in progress finishes first
        pass
    if close_asked.is_set():
        close_answered.wait(2.0)
    # last events and snapshot, then go
    with contextlib.suppress(Exception):
        events = local.drain_events()
        if events:
            send(("events", events))
        send_snap()
    with contextlib.suppress(Exception):
        conn.close()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
