"""``gcs logs list|pull``: the vehicle's onboard flight logs over MAVLink. The command line
of :func:`gcs.logs.console.logs_command` (the library modules never import typer)."""

from __future__ import annotations

from pathlib import Path

import typer

from gcs.flight_options import check_connect
from gcs.logs.console import Action
from gcs.terminal import BadInput, ExitCode


def register(app: typer.Typer) -> None:
    @app.command("logs", short_help="The vehicle's onboard flight logs: list or pull them.")
    def logs(
        action: Action = typer.Argument(..., help="list or pull."),
        log_id: int = typer.Argument(None, help="pull: the log's id (default: the last "
                                     "that is not empty)."),
        connect: str = typer.Option("", "--connect", callback=check_connect,
            help="The vehicle (pymavlink connection "
                 "string, e.g. udpin:0.0.0.0:14540)."),
        out: Path = typer.Option(Path("."), "--out", help="pull: the directory."),
        lockstep: bool = typer.Option(False, "--lockstep", help="The vehicle is a "
                                      "sitl-mock --lockstep."),
    ) -> None:
        """The vehicle's onboard flight logs (PX4 ULog .ulg, ArduPilot DataFlash .bin) over
        the MAVLink log protocol.

        LIST prints each log's id, start (UTC) and size. PULL [ID] downloads one (by
        default the last that is not empty) into --out with a progress bar, asking again
        for what a lossy link dropped; a download cut short leaves NAME.partial (exit 1) and
        the next pull of the same log resumes it. No vehicle, no such log, an empty log: exit 2."""
        # lazy: the command module imports its library only when run (gcs --help stays fast)
        from gcs.logs.console import logs_command

        try:
            code = logs_command(action, log_id, connect, out, lockstep)
        except BadInput as exc:
            typer.echo(str(exc), err=True)
            raise typer.Exit(int(ExitCode.BAD_INPUT)) from None
        raise typer.Exit(int(code))
