"""``gcs params pull|diff|push``: the vehicle's parameters as QGroundControl .params files.
The command line of :func:`gcs.params.console.params_command` (the library modules never
import typer)."""

from __future__ import annotations

from pathlib import Path

import typer

from gcs.flight_options import check_connect
from gcs.params.console import Action
from gcs.terminal import BadInput, ExitCode


def register(app: typer.Typer) -> None:
    @app.command("params", short_help="The vehicle's parameters: pull, diff or push .params.")
    def params(
        action: Action = typer.Argument(..., help="pull, diff or push."),
        files: list[Path] = typer.Argument(None, help="pull: a fleet file; diff: .params "
                                           "and/or fleet files; push: one .params file."),
        connect: str = typer.Option("", "--connect", callback=check_connect,
            help="The vehicle (pymavlink connection "
                 "string, e.g. udpin:0.0.0.0:14540)."),
        out: Path = typer.Option(None, "--out", help="pull: the .params file (one vehicle) "
                                 "or directory (a fleet)."),
        yes: bool = typer.Option(False, "--yes", help="push: write without asking."),
        lockstep: bool = typer.Option(False, "--lockstep", help="The vehicle is a "
                                      "sitl-mock --lockstep."),
    ) -> None:
        """The vehicle's parameters as QGroundControl .params files (tab-separated: vehicle
        id, component id, name, value, MAV_PARAM_TYPE).

        PULL --connect URL --out FILE, or FLEET.toml --out DIR (one file per vehicle, and
        the parameters that differ between them). DIFF two sources (files, or a file and
        --connect), or a fleet file: each difference, the odd vehicle marked; exit 1 if any
        differ. PUSH FILE --connect URL: shows each change, asks (unless --yes), writes each
        and reads it back; an unknown name, a wrong type or a value the vehicle rejects is
        named and the rest still written (exit 1). Bad input: exit 2."""
        # lazy: the command module imports its library only when run (gcs --help stays fast)
        from gcs.params.console import params_command

        try:
            code = params_command(action, list(files or []), connect, out, yes, lockstep,
                                  lambda question: typer.confirm(question, default=False))
        except BadInput as exc:
            typer.echo(str(exc), err=True)
            raise typer.Exit(int(ExitCode.BAD_INPUT)) from None
        raise typer.Exit(int(code))
