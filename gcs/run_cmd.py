"""`gcs run MISSION --headless`: fly a mission end to end and write its run directory.
`gcs run MISSION` (no ``--headless``) opens the terminal station on that mission instead
(:func:`gcs.fly_cmd.open_station`, the `gcs fly` machinery) with the same ``--connect``,
``--speed``, ``--signing-key`` and ``--mock-option``; ``--out``, ``--quiet`` and
``--keep-guid-timeout`` are headless-only (exit 2 otherwise).

Without ``--connect`` the bundled ``sitl-mock`` is started on a free loopback port with the
mission's vehicle (``--mission FILE``) and stopped afterwards. Before anything is started the
whole-flight plan (``gcs.plan.plan_report``, what ``gcs check`` prints) is made: a refused plan
(``--strict``: any plan/feasibility warning too) prints ``mission refused: <phase>: <why>`` and
exits 2; the engine's preflight checks the same plan again before arming and flies its routes.
SIGTERM and Ctrl-C abort: Hold, then the clear landing from where the vehicle is.
Exit codes: 0 the mission completed within its limits (over the whole flight); 1 it was
aborted or failed (reason printed); 2 the mission file is invalid or its plan refused
(nothing was started or armed).
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from gcs.bundled_mock import bundled_mock, mock_options
from gcs.flight_options import (
    connect_option,
    mock_option_option,
    signing_key_option,
    speed_option,
    web_option,
    web_options_or_exit,
    web_public_option,
    web_tiles_option,
    web_token_option,
)

if TYPE_CHECKING:  # imported when a command runs: `gcs --help` stays cheap
    from gcs.mission import Mission
    from gcs.plan import PlanReport


def register(app: typer.Typer) -> None:
    @app.command(
        "run", short_help="Fly a mission headless (exit code, run directory) or in the TUI."
    )
    def run(
        mission: Path = typer.Argument(..., help="Mission or fleet file (TOML)."),
        headless: bool = typer.Option(
            False, "--headless", help="No TUI: fly and exit. Without it the TUI opens."
        ),
        connect: str | None = connect_option(),
        out: Path | None = typer.Option(
            None, "--out", help="Run directory (default runs/<UTC>_<mission>)."
        ),
        speed: float = speed_option(),
        signing_key: Path | None = signing_key_option(),
        quiet: bool = typer.Option(False, "--quiet", help="No progress display."),
        strict: bool = typer.Option(
            False,
            "--strict",
            help="Refuse to fly on any plan/feasibility WARNING too (as `gcs check --strict`).",
        ),
        mock_option: list[str] = mock_option_option(),
        lockstep: bool = typer.Option(
            False,
            "--lockstep",
            help="Headless, vehicle = sitl-mock --lockstep (the bundled mock is started so): "
            "the vehicle's world advances only when the station has finished each step, as "
            "fast as the CPU allows; the flight is a function of mission, options and seed "
            "(docs/lockstep.md). Excludes --speed.",
        ),
        web: str | None = web_option(),
        web_public: bool = web_public_option(),
        web_token: str | None = web_token_option(),
        web_tiles: str | None = web_tiles_option(),
        pull_log: bool = typer.Option(
            False, "--pull-log", help="After the flight, download the vehicle's onboard log "
            "of it (ULog/DataFlash) into RUN_DIR/onboard/ (docs/vehicle-files.md)."
        ),
        keep_guid_timeout: bool = typer.Option(
            False,
            "--keep-guid-timeout",
            help="ArduPilot: leave GUID_TIMEOUT at the 1 s the preflight sets (default: set "
            "the old value back at the end).",
        ),
    ) -> None:
        """Fly MISSION: with --headless exit 0 only when it completed within its limits;
        without, open the terminal station (`gcs fly`) on MISSION."""
        from gcs.fleet import is_fleet_document
        from gcs.mission import MissionError, load_mission

        if is_fleet_document(mission):  # a fleet file: one session per vehicle
            from gcs.fleet.cli import run_fleet_command

            try:
                fleet_opts = mock_options(mock_option)
            except ValueError as exc:
                typer.echo(f"error: {exc}", err=True)
                raise typer.Exit(2) from None
            raise typer.Exit(
                run_fleet_command(
                    mission, headless=headless, connect=connect, out=out, speed=speed,
                    signing_key=signing_key, quiet=quiet, mock_options=fleet_opts,
                    lockstep=lockstep,
                    web=web_options_or_exit(web, web_public, web_token, web_tiles,
                                     out.parent if out is not None else Path("runs")),
                )
            )
        try:
            m = load_mission(mission)
        except MissionError as exc:
            typer.echo(str(exc), err=True)
            raise typer.Exit(2) from None
        if not headless:
            only = [
                name
                for name, given in (
                    ("--out", out is not None),
                    ("--quiet", quiet),
                    ("--keep-guid-timeout", keep_guid_timeout),
                    ("--lockstep", lockstep),
                )
                if given
            ]
            if only:
                typer.echo(
                    f"error: {', '.join(only)} applies to --headless only (the TUI opens "
                    "without it)",
                    err=True,
                )
                raise typer.Exit(2)
            if strict:
                from gcs.check_cmd import print_plan_report

                if print_plan_report(m, strict=True):
                    raise typer.Exit(2)
            from gcs.fly_cmd import open_station

            web_opts = web_options_or_exit(web, web_public, web_token, web_tiles, Path("runs"))
            raise typer.Exit(
                open_station(mission, connect, signing_key, speed, mock_option=mock_option,
                             web=web_opts)
            )
        key = None
        if signing_key is not None:
            from gcs.link import LinkError, load_signing_key

            try:
                key = load_signing_key(signing_key)
            except LinkError as exc:
                typer.echo(f"error: {exc}", err=True)
                raise typer.Exit(2) from None
        from gcs.record import default_run_dir

        try:
            mock_opts = mock_options(mock_option)
        except ValueError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        if connect is not None and mock_opts:
            typer.echo("error: --mock-option applies to the bundled mock only", err=True)
            raise typer.Exit(2)
        if lockstep and speed != 1.0:
            typer.echo("error: --lockstep and --speed exclude each other (lockstep runs as "
                       "fast as the CPU allows)", err=True)
            raise typer.Exit(2)
        if lockstep and connect is None:
            mock_opts["lockstep"] = True
        from gcs.plan import plan_report

        plan = plan_report(m)
        for line in plan.warnings:
            typer.echo(line, err=True)
        if plan.refused(strict):
            tag = " (--strict: warnings are errors)" if strict and not plan.errors else ""
            typer.echo(f"mission refused{tag}: {plan.reason(strict)}", err=True)
            raise typer.Exit(2)
        run_dir = out if out is not None else default_run_dir(m.name)
        web_opts = web_options_or_exit(web, web_public, web_token, web_tiles, run_dir.parent)
        code = _fly(
            m, mission, connect, run_dir, speed, key, signing_key, quiet, mock_opts,
            restore_params=not keep_guid_timeout, strict=strict, plan=plan, lockstep=lockstep,
            web=web_opts, pull_log=pull_log,
        )
        raise typer.Exit(code)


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


def _fly(
    m: Mission,
    mission_path: Path,
    connect: str | None,
    run_dir: Path,
    speed: float,
    key: bytes | None,
    key_path: Path | None,
    quiet: bool,
    mock_opts: dict[str, Any] | None = None,
    *,
    restore_params: bool = True,
    strict: bool = False,
    plan: PlanReport | None = None,
    lockstep: bool = False,
    web: Any = None,
    pull_log: bool = False,
) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from gcs.engine import FlightSession, RunResult, SessionEvent, run_mission
    from gcs.link import LockstepMismatch

    console = Console(stderr=True, quiet=quiet, soft_wrap=True)  # the terminal wraps
    holder: dict[str, object] = {}

    def on_event(ev: SessionEvent) -> None:
        if ev.kind in ("phase", "safety.fallback"):
            return
        style = {"critical": "bold red", "warning": "yellow"}.get(ev.severity, "")
        t = f"{ev.t_vehicle_s:8.2f}" if ev.t_vehicle_s is not None else "       -"
        console.print(
            f"[dim]{t}[/] {ev.kind}: {ev.message}", style=style, markup=True, highlight=False
        )

    done = threading.Event()

    def fly(url: str) -> None:
        try:
            _run(url)
        finally:
            done.set()

    def _run(url: str) -> None:
        try:
            _run_mission(url)
        except LockstepMismatch as exc:
            holder["refused"] = exc

    def _run_mission(url: str) -> None:
        holder["result"] = run_mission(
            m,
            url,
            run_dir,
            signing_key=key,
            time_scale=speed,
            on_event=on_event,
            on_session=lambda s: holder.__setitem__("session", s),
            restore_params=restore_params,
            strict=strict,
            plan=plan,
            lockstep=lockstep,
        )

    with contextlib.ExitStack() as stack:
        if connect is None:
            try:
                # exits by itself well after the planned flight if we are killed
                flight_s = m.plan.track_duration_s + m.plan.hold_s + 180.0
                mock = stack.enter_context(
                    bundled_mock(
                        mission_path.resolve(),
                        speed,
                        key_path,
                        run_dir / "mock",
                        mock_opts,
                        max_wall_s=max(300.0, 3.0 * flight_s / speed),
                    )
                )
            except RuntimeError as exc:
                console.print(f"error: bundled sitl-mock did not start: {exc}", style="bold red")
                print(run_dir)
                return 1
            url = mock.gcs_url
            console.print(
                f"bundled sitl-mock started (pid {mock.pid}, speed {speed:g}x), "
                f"GCS on {url}; observers: {mock.monitor_url}"
            )
        else:
            url = connect
        if web is not None:  # the read-only web view (gcs.web): pulls snapshots, never blocks
            from gcs.web.live import serving, session_sources

            stack.enter_context(serving(web, session_sources(lambda: holder.get("session")),
                                        title=m.name,
                                        say=lambda line: typer.echo(line, err=True)))
        worker = threading.Thread(target=fly, args=(url,), name="gcs-run", daemon=True)
        worker.start()
        progress = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            TextColumn("{task.percentage:>3.0f}%"),
            TimeRemainingColumn(),
            console=console,
            transient=True,
            disable=quiet,
        )
        old_term = _abort_on_sigterm()
        try:
            with progress:
                task = progress.add_task("connecting", total=1.0)
                # an Event, not Thread.join: a signal raised inside join() can leave the
                # thread looking finished (CPython < 3.13), and the abort would not be awaited
                while not done.wait(0.2):
                    sess = holder.get("session")
                    if isinstance(sess, FlightSession) and not sess.closed:
                        snap = sess.snapshot()
                        desc = f"{snap.phase:<10} {snap.mode:<12} t={snap.elapsed_s:6.1f}s"
                        if snap.solve_ms_median is not None:
                            desc += f" solve {snap.solve_ms_median:.1f}ms"
                        progress.update(task, completed=snap.progress, description=desc)
        except (KeyboardInterrupt, _Terminated) as exc:
            sess = holder.get("session")
            if isinstance(sess, FlightSession):
                why = "SIGTERM" if isinstance(exc, _Terminated) else "interrupted"
                console.print(
                    f"{why}: abort (hold, then the clear landing)", style="bold red"
                )
                sess.abort()
                done.wait(180.0 / max(speed, 1.0) + 30.0)
        finally:
            _restore_sigterm(old_term)
        if pull_log and done.is_set():  # the vehicle (bundled mock too) is still there
            from gcs.logs.pull import pull_after_flight

            console.print(pull_after_flight(url, run_dir, lockstep=lockstep), markup=False)
    refused = holder.get("refused")
    if refused is not None:  # found at connect, nothing armed: one line, even with --quiet
        print(f"error: {refused}", file=sys.stderr)
        return 2
    res = holder.get("result")
    if not isinstance(res, RunResult):
        console.print("run ended without a result", style="bold red")
        print(run_dir)
        return 1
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
    by_phase = s.get("min_clearance_by_phase_m") or {}
    if by_phase:
        console.print(
            "min clearance over the whole flight: "
            + ", ".join(
                f"{ph} {'-' if c is None else f'{c:.2f} m'}" for ph, c in by_phase.items()
            )
        )
    print(res.run_dir)
    return int(res.exit_code)


def _clearances(summary: dict[str, Any]) -> str:
    """``min_clearance_m`` for the console: ``none (no obstacles)`` or ``0.41 m`` per obstacle
    (``-`` for one never measured)."""
    values = summary.get("min_clearance_m") or []
    if not values:
        return "none (no obstacles)"
    return ", ".join("-" if c is None else f"{c:.2f} m" for c in values)
