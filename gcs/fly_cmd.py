"""`gcs fly [MISSION]`: the Textual terminal ground station (see gcs/tui/). `gcs run MISSION`
without ``--headless`` opens the same station on that mission (:func:`open_station`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from gcs.flight_options import (
    SPEED_MAX,
    SPEED_MIN,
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


def open_station(
    mission: Path | None,
    connect: str | None,
    signing_key: Path | None,
    speed: float,
    missions_dir: Path = Path("missions"),
    mock_option: list[str] | None = None,
    web: Any = None,
) -> int:
    """Check the arguments (one-line error, exit 2), then run the station until the operator
    quits; returns its exit code. ``mock_option``: ``--mock-option KEY=VALUE`` items for the
    bundled mock (refused with ``connect``); ``web``: a checked
    :class:`gcs.web.live.WebOptions` (the read-only live view beside the station), or None."""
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
        typer.echo("--mock-option: applies to the bundled mock only, not with --connect", err=True)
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
            mission,
            headless=False,
            connect=connect,
            out=None,
            speed=speed,
            signing_key=signing_key,
            quiet=False,
            mock_options=opts,
            web=web,
        )
    from gcs.tui.app import run_app

    return int(run_app(mission, connect, signing_key, speed, missions_dir, opts, web=web) or 0)


def register(app: typer.Typer) -> None:
    @app.command(
        "fly", short_help="Fly from the terminal (TUI): live panels, keys for each command."
    )
    def fly(
        mission: Path | None = typer.Argument(
            None, help="Mission file (TOML); without it a picker over --missions-dir opens."
        ),
        connect: str | None = connect_option(),
        signing_key: Path | None = signing_key_option(),
        speed: float = speed_option(),
        missions_dir: Path = typer.Option(
            Path("missions"), "--missions-dir", help="Folder the mission picker lists."
        ),
        mock_option: list[str] = mock_option_option(),
        web: str | None = web_option(),
        web_public: bool = web_public_option(),
        web_token: str | None = web_token_option(),
        web_tiles: str | None = web_tiles_option(),
    ) -> None:
        """Fly from the terminal: vehicle, mission and controller panels; keys for every command.
        With --web, a read-only web page shows the same flight (docs/web.md)."""
        web_opts = web_options_or_exit(web, web_public, web_token, web_tiles, Path("runs"))
        code = open_station(
            mission, connect, signing_key, speed, missions_dir, mock_option, web=web_opts
        )
        if code:
            raise typer.Exit(code)
