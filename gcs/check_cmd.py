"""`gcs check MISSION`: validate a mission and print the preflight numbers; nothing is flown
(the command line of :func:`gcs.check.check`)."""

from __future__ import annotations

from pathlib import Path

import typer

from gcs.flight_options import check_connect
from gcs.terminal import BadInput, ExitCode


def register(app: typer.Typer) -> None:
    @app.command(
        "check", short_help="Validate a mission: preflight, whole-flight plan, feasibility."
    )
    def check(
        mission: Path = typer.Argument(..., help="Mission or fleet file (TOML)."),
        strict: bool = typer.Option(
            False, "--strict", help="Treat every plan/feasibility WARNING as an error (exit 2)."
        ),
        origin: str = typer.Option(
            "", "--origin", help="LAT,LON,ALT (m AMSL) standing in for the vehicle's origin of "
            "an [origin] source = ... mission (docs/missions-geo.md)."
        ),
        connect: str = typer.Option(
            "", "--connect", callback=check_connect,
            help="Also read the vehicle's offboard parameters (speed limits, "
            "loss timeout and action, RC-loss exceptions) and check them against the mission."
        ),
    ) -> None:
        """Validate MISSION and print preflight numbers (Theorem 1 margin), the whole-flight
        plan (clearance per phase) and the reference's feasibility; exit 2 if invalid or
        refused (with --strict also on any warning)."""
        # lazy: the command module imports its library only when run (gcs --help stays fast)
        from gcs.check import check as check_mission

        try:
            code = check_mission(mission, strict, origin, connect)
        except BadInput as exc:
            typer.echo(str(exc), err=True)
            raise typer.Exit(int(ExitCode.BAD_INPUT)) from None
        raise typer.Exit(int(code))
