"""`gcs run MISSION --headless`: fly a mission end to end and write its run directory.
`gcs run MISSION` (no ``--headless``) opens the terminal station on that mission instead
(:func:`gcs.station.open_station`, the `gcs fly` machinery) with the same ``--connect``,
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
(nothing was started or armed). This module is the command line only; what it does is
:func:`gcs.run.run`.
"""

from __future__ import annotations

from pathlib import Path

import typer

from gcs.flight_options import (
    connect_option,
    mock_option_option,
    signing_key_option,
    speed_option,
    web_flags,
    web_option,
    web_public_option,
    web_tiles_option,
    web_token_option,
)
from gcs.terminal import BadInput, ExitCode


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
        # lazy: the command module imports its library only when run (gcs --help stays fast)
        from gcs.run import RunRequest
        from gcs.run import run as run_mission

        req = RunRequest(
            mission, web_flags(web, web_public, web_token, web_tiles), headless=headless,
            connect=connect, out=out, speed=speed, signing_key=signing_key, quiet=quiet,
            strict=strict, mock_option=list(mock_option), lockstep=lockstep,
            pull_log=pull_log, keep_guid_timeout=keep_guid_timeout,
        )
        try:
            code = run_mission(req)
        except BadInput as exc:
            typer.echo(str(exc), err=True)
            raise typer.Exit(int(ExitCode.BAD_INPUT)) from None
        raise typer.Exit(int(code))
