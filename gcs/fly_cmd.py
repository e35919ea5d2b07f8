"""`gcs fly [MISSION]`: the Textual terminal ground station (see gcs/tui/), opened by
:func:`gcs.station.open_station` (`gcs run MISSION` without ``--headless`` opens the same)."""

from __future__ import annotations

from pathlib import Path

import typer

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
from gcs.terminal import BadInput, ExitCode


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
        # lazy: the command module imports its library only when run (gcs --help stays fast)
        from gcs.station import StationRequest, open_station

        web_opts = web_options_or_exit(web, web_public, web_token, web_tiles, Path("runs"))
        try:
            code = open_station(StationRequest(mission, connect, signing_key, speed,
                                               missions_dir, list(mock_option), web=web_opts))
        except BadInput as exc:
            typer.echo(str(exc), err=True)
            raise typer.Exit(int(ExitCode.BAD_INPUT)) from None
        if code:
            raise typer.Exit(int(code))
