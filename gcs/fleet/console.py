"""A fleet from the command line (`gcs run FLEET [--headless]`, `gcs fly FLEET`): the options
checked against the fleet file, then the fleet station (:mod:`gcs.fleet.tui`) or the headless
run (:func:`gcs.fleet.run.run_fleet`) with its log and result on the console (stderr; the run
directory alone on stdout)."""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rich.console import Console

import gcs.fleet.run as fleet_run
from gcs.events import EventKind, Severity
from gcs.fleet.run import FleetRun
from gcs.fleet.schema import FLEET_MOCK_OPTIONS, Fleet, MissionError, load_fleet
from gcs.record import check_run_dir, default_run_dir
from gcs.terminal import BadInput, ExitCode, echo

if TYPE_CHECKING:
    from gcs.engine.types import SessionEvent

#: sitl-mock options a fleet sets for each vehicle itself (not via --mock-option).
PER_VEHICLE_MOCK_OPTIONS = FLEET_MOCK_OPTIONS


class FleetInterrupted(RuntimeError):
    """SIGTERM or Ctrl-C during a headless fleet run: the run ends as a failed one does
    (:func:`gcs.fleet.run.run_fleet`: every vehicle aborts, Hold then land; the records are
    written and the bundled mocks stopped)."""


@contextlib.contextmanager
def _abort_on_signals() -> Iterator[None]:
    """SIGTERM and SIGINT raise :class:`FleetInterrupted` in the main thread (once: a second
    signal must not break the landing under way); the old handlers are restored after.
    Outside the main thread, where signals cannot be set, nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []

    def handler(sig: int, _frame: Any) -> None:
        if not fired:
            fired.append(sig)
            raise FleetInterrupted(f"{signal.Signals(sig).name}: the fleet aborts (Hold, land)")

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


@dataclass(frozen=True)
class FleetRequest:
    """A fleet command's options: ``headless`` (else the fleet station), ``connect`` and
    ``signing_key`` (refused: both are per vehicle in the fleet file), ``out`` (run directory;
    None: runs/<UTC>_<fleet>), ``speed`` (vehicle time / wall time), ``quiet`` (headless: no
    log), ``mock_options`` (checked sitl-mock options for every bundled vehicle), ``web`` (a
    checked :class:`gcs.web.live.WebOptions`, or None), ``lockstep`` (headless, every vehicle a
    bundled mock)."""

    headless: bool
    connect: str | None
    out: Path | None
    speed: float
    signing_key: Path | None
    quiet: bool
    mock_options: dict[str, Any]
    web: Any = None
    lockstep: bool = False


def load_checked(path: Path, req: FleetRequest) -> Fleet:
    """The fleet file read and ``req`` checked against it; :class:`BadInput` naming the first
    problem (an invalid file, an option a fleet sets per vehicle, lockstep misused)."""
    try:
        fleet = load_fleet(path)
    except MissionError as exc:
        raise BadInput(f"invalid fleet: {exc}") from None
    bad = [
        name
        for name, given in (
            ("--connect (connections are per vehicle in the fleet file)", req.connect is not None),
            ("--signing-key", req.signing_key is not None),
        )
        if given
    ]
    if bad:
        raise BadInput(f"error: {', '.join(bad)}: not available for a fleet")
    per_vehicle = sorted(set(req.mock_options) & set(PER_VEHICLE_MOCK_OPTIONS))
    if per_vehicle:
        raise BadInput(
            f"error: --mock-option {', '.join(per_vehicle)}: set per vehicle by the fleet "
            "(instance = index, sysid, home_offset = home, autopilot)")
    if req.lockstep and (not req.headless or req.speed != 1.0):
        raise BadInput("error: --lockstep applies to --headless, without --speed")
    if req.lockstep and not all(v.bundled for v in fleet.vehicles):
        raise BadInput("error: --lockstep: every vehicle of the fleet must be a bundled mock "
                       "(connection = \"mock\")")
    if not req.headless and req.quiet:
        raise BadInput("error: --quiet applies to --headless only")
    return fleet


def fleet_command(path: Path, req: FleetRequest) -> int:
    """Check, fly and report the fleet at ``path``: OK when every vehicle completed within its
    limits and no separation breach, FAILED otherwise; :class:`BadInput` before anything
    starts. Without ``req.headless`` the fleet station runs until the operator quits (its own
    exit code)."""
    fleet = load_checked(path, req)
    run_dir = req.out if req.out is not None else default_run_dir(fleet.name)
    check_run_dir(run_dir, "--out" if req.out is not None else "run directory")
    if not req.headless:
        # lazy: Textual (the fleet station) only without --headless
        from gcs.fleet.tui import run_fleet_app

        return run_fleet_app(fleet, run_dir, req.speed, req.mock_options, web=req.web)

    console = Console(stderr=True, quiet=req.quiet)
    console.print(
        f"fleet {fleet.name}: {len(fleet.vehicles)} vehicles, min separation "
        f"{fleet.min_separation:g} m, cross-vehicle term {'on' if fleet.avoidance else 'OFF'}"
    )
    res = _fly(fleet, run_dir, req, console)
    _print_result(res, console)
    echo(res.run_dir)
    return ExitCode(res.exit_code)


def _fly(fleet: Fleet, run_dir: Path, req: FleetRequest, console: Console) -> FleetRun:
    """The headless fleet flight, its events logged on ``console`` (seconds since the start),
    inside the web view when asked."""
    t0 = time.monotonic()

    def on_event(name: str, ev: SessionEvent) -> None:
        if ev.kind == EventKind.SAFETY_FALLBACK or (
            ev.kind == EventKind.PHASE and ev.severity == Severity.INFO
        ):
            if ev.kind == EventKind.PHASE:
                console.print(f"[dim]{time.monotonic() - t0:7.1f}[/] {name}: {ev.message}",
                              highlight=False)
            return
        style = {"critical": "bold red", "warning": "yellow"}.get(ev.severity, "")
        console.print(
            f"[dim]{time.monotonic() - t0:7.1f}[/] {name}: {ev.kind}: {ev.message}",
            style=style, highlight=False,
        )

    box: dict[str, Any] = {}
    with contextlib.ExitStack() as stack:
        if req.web is not None:  # the read-only web view (gcs.web): pulls snapshots, never blocks
            # lazy: the web view (gcs.web) only with --web
            from gcs.web.live import fleet_sources, serving

            stack.enter_context(serving(req.web, fleet_sources(lambda: box.get("flight")),
                                        title=fleet.name, separation_m=fleet.min_separation,
                                        say=lambda line: echo(line, err=True)))
        stack.enter_context(_abort_on_signals())
        # fleet_run.run_fleet looked up when called: the tests' stand-in for a flight
        return fleet_run.run_fleet(fleet, run_dir, time_scale=req.speed,
                                   mock_options=req.mock_options, on_event=on_event,
                                   lockstep=req.lockstep,
                                   on_flight=lambda f: box.__setitem__("flight", f))



def _print_result(res: FleetRun, console: Console) -> None:
    """The fleet's result, one line per vehicle, and the separation it kept."""
    s = res.summary
    style = "bold green" if res.exit_code == 0 else "bold red"
    console.print(f"{s['result']}: {s['reason']}", style=style)
    guarded = s.get("guarded_steps") or {}
    for name, vs in s["vehicles"].items():
        rmse = vs.get("rmse_m")
        console.print(
            f"  {name}: {vs.get('result')}, rmse "
            f"{'-' if rmse is None else f'{rmse:.3f}'} m, solve median "
            f"{vs.get('solve_ms_median') or 0:.2f} ms p99 {vs.get('solve_ms_p99') or 0:.2f} ms, "
            f"missed periods {vs.get('missed_periods')}, guarded commands "
            f"{guarded.get(name, '-')}"
        )
    console.print(
        f"min separation {s['min_separation_m']} m (limit {s['separation_limit_m']:g} m); "
        f"pairs {s['pairs']}; breaches {len(s['breaches'])}"
    )
