"""A headless flight on the console (`gcs run MISSION --headless`), in its phases: the vehicle
(the bundled sitl-mock started on free loopback ports, or ``--connect``), the web view around
it, the flight on a worker thread (:func:`gcs.engine.run_mission`) watched by a progress bar,
SIGTERM and Ctrl-C turned into an abort (Hold, then the clear landing), the onboard log pulled
(``--pull-log``), then the result lines. The log and result go to stderr, the run directory
alone to stdout."""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import TYPE_CHECKING, Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from gcs.bundled_mock import SpawnedMock, spawn_bundled, started_bundled
from gcs.engine import FlightSession, RunResult, SessionEvent, run_mission
from gcs.events import EventKind
from gcs.link import LockstepMismatch
from gcs.terminal import ExitCode, echo

if TYPE_CHECKING:
    from gcs.run import HeadlessFlight, RunRequest


class _Terminated(Exception):  # noqa: N818 - a signal, not an error
    """SIGTERM arrived while flying."""


def _abort_on_sigterm() -> Any:
    """Make SIGTERM raise :class:`_Terminated` in the main thread; returns the old handler
    (None when not in the main thread, where signals cannot be set)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    fired = []

    def handler(_sig: int, _frame: Any) -> None:
        if not fired:  # once: a second SIGTERM must not break the abort under way
            fired.append(True)
            raise _Terminated()

    return signal.signal(signal.SIGTERM, handler)


def _restore_sigterm(old: Any) -> None:
    if old is not None:
        signal.signal(signal.SIGTERM, old)


class _Worker:
    """The flight on its own thread: the session once it exists (the progress bar polls it,
    an abort goes to it), then the result, or the lockstep refusal found at connect."""

    def __init__(self, flight: HeadlessFlight, req: RunRequest, console: Console) -> None:
        self.flight, self.req, self.console = flight, req, console
        self.session: FlightSession | None = None
        self.result: RunResult | None = None
        self.refused: Exception | None = None
        self.done = threading.Event()

    def start(self, url: str) -> None:
        threading.Thread(target=self._fly, args=(url,), name="gcs-run", daemon=True).start()

    def _on_event(self, ev: SessionEvent) -> None:
        if ev.kind in (EventKind.PHASE, EventKind.SAFETY_FALLBACK):
            return
        style = {"critical": "bold red", "warning": "yellow"}.get(ev.severity, "")
        t = f"{ev.t_vehicle_s:8.2f}" if ev.t_vehicle_s is not None else "       -"
        self.console.print(
            f"[dim]{t}[/] {ev.kind}: {ev.message}", style=style, markup=True, highlight=False
        )

    def _fly(self, url: str) -> None:
        f, req = self.flight, self.req
        try:
            self.result = run_mission(
                f.mission, url, f.run_dir, signing_key=f.key, time_scale=req.speed,
                on_event=self._on_event, on_session=self._on_session,
                restore_params=not req.keep_guid_timeout, strict=req.strict, plan=f.plan,
                lockstep=req.lockstep,
            )
        except LockstepMismatch as exc:
            self.refused = exc
        finally:
            self.done.set()

    def _on_session(self, session: FlightSession) -> None:
        self.session = session


def fly_on_console(flight: HeadlessFlight, req: RunRequest,
                   spawned: SpawnedMock | None = None) -> ExitCode:
    """Fly ``flight`` headless with the console log (``req.quiet``: none); OK only when it
    completed within its limits, FAILED when it aborted, failed or the bundled mock did not
    start, BAD_INPUT when the vehicle refused lockstep at connect (nothing armed).
    ``spawned``: the bundled mock, its process already started (:func:`gcs.run.run`), else
    started here (without ``req.connect``)."""
    console = Console(stderr=True, quiet=req.quiet, soft_wrap=True)  # the terminal wraps
    worker = _Worker(flight, req, console)
    with contextlib.ExitStack() as stack:
        url = _vehicle(stack, flight, req, console, spawned)
        if url is None:
            echo(flight.run_dir)
            return ExitCode.FAILED
        if flight.web is not None:  # the read-only web view (gcs.web): pulls snapshots
            # lazy: the web view (gcs.web) only with --web
            from gcs.web.live import serving, session_sources

            stack.enter_context(serving(flight.web, session_sources(lambda: worker.session),
                                        title=flight.mission.name,
                                        say=lambda line: echo(line, err=True)))
        worker.start(url)
        _watch(worker, console, req)
        if req.pull_log and worker.done.is_set():  # the vehicle (bundled mock too) is still there
            from gcs.logs.pull import pull_after_flight  # lazy: the log client with --pull-log only

            console.print(pull_after_flight(url, flight.run_dir, lockstep=req.lockstep),
                          markup=False)
    if worker.refused is not None:  # found at connect, nothing armed: one line, even --quiet
        echo(f"error: {worker.refused}", err=True)
        return ExitCode.BAD_INPUT
    if worker.result is None:
        console.print("run ended without a result", style="bold red")
        echo(flight.run_dir)
        return ExitCode.FAILED
    _print_result(worker.result, console)
    echo(worker.result.run_dir)
    return ExitCode(worker.result.exit_code)



def _vehicle(stack: contextlib.ExitStack, flight: HeadlessFlight, req: RunRequest,
             console: Console, spawned: SpawnedMock | None) -> str | None:
    """The URL the station connects to: ``req.connect``, or the bundled mock's (``spawned``,
    or started here), awaited and stopped on ``stack`` (None, said on ``console``, when it
    did not start)."""
    if req.connect is not None:
        return req.connect
    m = flight.mission
    try:
        if spawned is None:
            # exits by itself well after the planned flight if we are killed
            flight_s = m.plan.track_duration_s + m.plan.hold_s + 180.0
            spawned = spawn_bundled(
                req.mission.resolve(),
                req.speed,
                req.signing_key,
                flight.run_dir / "mock",
                flight.mock_opts,
                max_wall_s=max(300.0, 3.0 * flight_s / req.speed),
            )
        mock = stack.enter_context(started_bundled(spawned))
    except RuntimeError as exc:
        console.print(f"error: bundled sitl-mock did not start: {exc}", style="bold red")
        return None
    console.print(
        f"bundled sitl-mock started (pid {mock.pid}, speed {req.speed:g}x), "
        f"GCS on {mock.gcs_url}; observers: {mock.monitor_url}"
    )
    return mock.gcs_url


def _watch(worker: _Worker, console: Console, req: RunRequest) -> None:
    """The progress bar until the flight ends; SIGTERM or Ctrl-C abort it (Hold, then the
    clear landing), and the abort is waited for."""
    progress = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TimeRemainingColumn(),
        console=console,
        transient=True,
        disable=req.quiet,
    )
    old_term = _abort_on_sigterm()
    try:
        with progress:
            task = progress.add_task("connecting", total=1.0)
            # an Event, not Thread.join: a signal raised inside join() can leave the
            # thread looking finished (CPython < 3.13), and the abort would not be awaited
            while not worker.done.wait(0.2):
                sess = worker.session
                if sess is not None and not sess.closed:
                    snap = sess.snapshot()
                    desc = f"{snap.phase:<10} {snap.mode:<12} t={snap.elapsed_s:6.1f}s"
                    if snap.solve_ms_median is not None:
                        desc += f" solve {snap.solve_ms_median:.1f}ms"
                    progress.update(task, completed=snap.progress, description=desc)
    except (KeyboardInterrupt, _Terminated) as exc:
        sess = worker.session
        if sess is not None:
            why = "SIGTERM" if isinstance(exc, _Terminated) else "interrupted"
            console.print(f"{why}: abort (hold, then the clear landing)", style="bold red")
            sess.abort()
            worker.done.wait(180.0 / max(req.speed, 1.0) + 30.0)
    finally:
        _restore_sigterm(old_term)


def _print_result(res: RunResult, console: Console) -> None:
    """The result and reason, the tracking figures, the reference time lost, the clearance
    per phase."""
    s = res.summary
    style = "bold green" if res.exit_code == 0 else "bold red"
    console.print(f"{res.result}: {res.reason}", style=style)
    if s.get("rmse_m") is not None:
        console.print(
            f"rmse {s['rmse_m']:.3f} m, max err {s['max_err_m']:.3f} m, yaw rmse "
            f"{s['yaw_rmse_rad']:.3f} rad, min clearance {_clearances(s)}, "
            f"fallbacks {s['fallbacks']}, solve median {s['solve_ms_median']:.2f} ms "
            f"p99 {s['solve_ms_p99']:.2f} ms"
        )
    if s.get("reference_time_lost_s"):
        console.print(f"reference timing: the mission took {s['reference_time_lost_s']:.1f} s "
                      "longer than planned (start ramp, and waiting for the vehicle)")
    if not res.record_complete:
        console.print(record_line(s), style="bold red", markup=False)
    by_phase = s.get("min_clearance_by_phase_m") or {}
    if by_phase:
        console.print(
            "min clearance over the whole flight: "
            + ", ".join(
                f"{ph} {'-' if c is None else f'{c:.2f} m'}" for ph, c in by_phase.items()
            )
        )


def record_line(summary: dict[str, Any]) -> str:
    """One line on an incomplete record: the first write that failed (file, vehicle time,
    error) and the writes dropped after it; or that summary.json was not written."""
    rec = summary.get("record") or {}
    first = rec.get("first_failure")
    if not first:
        return "record incomplete: summary.json was not written"
    t = first.get("t_vehicle_s")
    at = "before the first vehicle time" if t is None else f"at vehicle time {t:.2f} s"
    return (f"record incomplete: {first.get('file')} stopped {at} ({first.get('error')}); "
            f"{rec.get('dropped_writes', 0)} writes dropped after it")


def _clearances(summary: dict[str, Any]) -> str:
    """``min_clearance_m`` for the console: ``none (no obstacles)`` or ``0.41 m`` per obstacle
    (``-`` for one never measured)."""
    values = summary.get("min_clearance_m") or []
    if not values:
        return "none (no obstacles)"
    return ", ".join("-" if c is None else f"{c:.2f} m" for c in values)
