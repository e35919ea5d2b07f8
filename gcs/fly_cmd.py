"""`gcs fly [MISSION]`: the Textual terminal ground station (see gcs/tui/). `gcs run MISSION`
without ``--headless`` opens the same station on that mission (:func:`open_station`)."""

from __future__ import annotations

from pathlib import Path

import typer

#: --speed range the station accepts (the bundled mock's factor, or SITL's lockstep one).
SPEED_MIN, SPEED_MAX = 0.1, 50.0


def open_station(
    mission: Path | None,
    connect: str | None,
    signing_key: Path | None,
    speed: float,
    missions_dir: Path = Path("missions"),
    mock_option: list[str] | None = None,
) -> int:
    """Check the arguments (one-line error, exit 2), then run the station until the operator
    quits; returns its exit code. ``mock_option``: ``--mock-option KEY=VALUE`` items for the
    bundled mock (refused with ``connect``)."""
    from gcs.bundled_mock import mock_options

    if signing_key is not None and not signing_key.is_file():
        typer.echo(f"--signing-key: {signing_key}: no such file", err=True)
        return 2
    if mission is not None and not mission.is_file():
        typer.echo(f"MISSION: {mission}: no such file", err=True)
        return 2
    if not SPEED_MIN <= speed <= SPEED_MAX:
        typer.echo(f"--speed: {speed:g} outside {SPEED_MIN:g}..{SPEED_MAX:g}", err=True)
        return 2
    if connect is not None and mock_option:
        typer.echo("--mock-option: applies to the bundled mock only, not with --connect",
                   err=True)
        return 2
    try:
        opts = mock_options(list(mock_option or []))
    except ValueError as exc:
        typer.echo(str(exc), err=True)
        return 2
    from gcs.fleet import is_fleet_document

    if mission is not None and is_fleet_document(mission):  # a fleet: gcs.fleet.tui
        from gcs.fleet.cli import run_fleet_command

        return run_fleet_command(
            mission, headless=False, connect=connect, out=None, speed=speed,
            signing_key=signing_key, quiet=False, mock_options=opts,
        )
    from gcs.tui.app import run_app

    return int(run_app(mission, connect, signing_key, speed, missions_dir, opts) or 0)


def register(app: typer.Typer) -> None:
    @app.command(
        "fly", short_help="Fly from the terminal (TUI): live panels, keys for each command."
    )
    def fly(
        mission: Path | None = typer.Argument(
            None, help="Mission file (TOML); without it a picker over --missions-dir opens."
        ),
        connect: str | None = typer.Option(
            None,
            "--connect",
            help="Vehicle URL, e.g. udpin:127.0.0.1:14540 (PX4 SITL). Default: start the "
            "bundled sitl-mock and connect to it.",
        ),
        signing_key: Path | None = typer.Option(
            None, "--signing-key", help="MAVLink 2 signing passphrase file (one line)."
        ),
        speed: float = typer.Option(
            1.0,
            "--speed",
            min=SPEED_MIN,
            max=SPEED_MAX,
            help="Vehicle time / wall time: the bundled mock runs K times faster than real "
            "time; with --connect, the vehicle's own speed factor (SITL lockstep).",
        ),
        missions_dir: Path = typer.Option(
            Path("missions"), "--missions-dir", help="Folder the mission picker lists."
        ),
        mock_option: list[str] = typer.Option(
            [],
            "--mock-option",
            metavar="KEY=VALUE",
            help="Bundled mock only: KEY=VALUE sitl-mock option, e.g. autopilot=ardupilot, "
            "prearm_s=2, plant=px4, wind=1,0,0, loss=0.2 (repeatable).",
        ),
    ) -> None:
        """Fly from the terminal: vehicle, mission and controller panels; keys for every command."""
        code = open_station(mission, connect, signing_key, speed, missions_dir, mock_option)
        if code:
            raise typer.Exit(code)
