"""`gcs run FLEET [--headless]` and `gcs fly FLEET`: the command-line side of
:func:`gcs.fleet.run.run_fleet` and of the fleet station (:mod:`gcs.fleet.tui`)."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Any

import typer

from gcs.fleet.schema import MissionError, load_fleet

#: sitl-mock options a fleet sets for each vehicle itself (not via --mock-option).
PER_VEHICLE_MOCK_OPTIONS = ("instance", "sysid", "home_offset", "autopilot")


def run_fleet_command(
    path: Path,
    *,
    headless: bool,
    connect: str | None,
    out: Path | None,
    speed: float,
    signing_key: Path | None,
    quiet: bool,
    mock_options: dict[str, Any],
    web: Any = None,
    lockstep: bool = False,
) -> int:
    """Validate, fly and report a fleet; returns the exit code (0 every vehicle completed
    within its limits and no separation breach, 1 otherwise, 2 invalid file or options).
    ``web``: a :class:`gcs.web.live.WebOptions`, the read-only live view around the flight."""
    from rich.console import Console

    from gcs.engine.types import SessionEvent
    from gcs.fleet.run import run_fleet
    from gcs.record import default_run_dir

    try:
        fleet = load_fleet(path)
    except MissionError as exc:
        typer.echo(f"invalid fleet: {exc}", err=True)
        return 2
    bad = [
        name
        for name, given in (
            ("--connect (connections are per vehicle in the fleet file)", connect is not None),
            ("--signing-key", signing_key is not None),
        )
        if given
    ]
    if bad:
        typer.echo(f"error: {', '.join(bad)}: not available for a fleet", err=True)
        return 2
    per_vehicle = sorted(set(mock_options) & set(PER_VEHICLE_MOCK_OPTIONS))
    if per_vehicle:
        typer.echo(
            f"error: --mock-option {', '.join(per_vehicle)}: set per vehicle by the fleet "
            "(instance = index, sysid, home_offset = home, autopilot)", err=True,
        )
        return 2
    if lockstep and (not headless or speed != 1.0):
        typer.echo("error: --lockstep applies to --headless, without --speed", err=True)
        return 2
    if lockstep and not all(v.bundled for v in fleet.vehicles):
        typer.echo("error: --lockstep: every vehicle of the fleet must be a bundled mock "
                   "(connection = \"mock\")", err=True)
        return 2
    if not headless:
        if quiet:
            typer.echo("error: --quiet applies to --headless only", err=True)
            return 2
        from gcs.fleet.tui import run_fleet_app
        from gcs.record import default_run_dir

        return run_fleet_app(fleet, out if out is not None else default_run_dir(fleet.name),
                             speed, mock_options, web=web)
    console = Console(stderr=True, quiet=quiet)
    t0 = time.monotonic()

    def on_event(name: str, ev: SessionEvent) -> None:
        if ev.kind in ("safety.fallback",) or (ev.kind == "phase" and ev.severity == "info"):
            if ev.kind == "phase":
                console.print(f"[dim]{time.monotonic() - t0:7.1f}[/] {name}: {ev.message}",
                              highlight=False)
            return
        style = {"critical": "bold red", "warning": "yellow"}.get(ev.severity, "")
        console.print(
            f"[dim]{time.monotonic() - t0:7.1f}[/] {name}: {ev.kind}: {ev.message}",
            style=style, highlight=False,
        )

    run_dir = out if out is not None else default_run_dir(fleet.name)
    console.print(
        f"fleet {fleet.name}: {len(fleet.vehicles)} vehicles, min separation "
        f"{fleet.min_separation:g} m, cross-vehicle term {'on' if fleet.avoidance else 'OFF'}"
    )
    box: dict[str, Any] = {}
    with contextlib.ExitStack() as stack:
        if web is not None:  # the read-only web view (gcs.web): pulls snapshots, never blocks
            from gcs.web.live import fleet_sources, serving

            stack.enter_context(serving(web, fleet_sources(lambda: box.get("flight")),
                                        title=fleet.name, separation_m=fleet.min_separation,
                                        say=lambda line: typer.echo(line, err=True)))
        res = run_fleet(fleet, run_dir, time_scale=speed, mock_options=mock_options,
                        on_event=on_event, lockstep=lockstep,
                        on_flight=lambda f: box.__setitem__("flight", f))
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
    print(res.run_dir)
    return res.exit_code
