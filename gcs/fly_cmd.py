"""`gcs fly [MISSION]`: the Textual terminal ground station (see gcs/tui/)."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("fly")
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
            min=0.1,
            max=50.0,
            help="Vehicle time / wall time: the bundled mock runs K times faster than real "
            "time; with --connect, the vehicle's own speed factor (SITL lockstep).",
        ),
        missions_dir: Path = typer.Option(
            Path("missions"), "--missions-dir", help="Folder the mission picker lists."
        ),
    ) -> None:
        """Fly from the terminal: vehicle, mission and controller panels; keys for every command."""
        if signing_key is not None and not signing_key.is_file():
            typer.echo(f"--signing-key: {signing_key}: no such file", err=True)
            raise typer.Exit(2)
        if mission is not None and not mission.is_file():
            typer.echo(f"MISSION: {mission}: no such file", err=True)
            raise typer.Exit(2)
        from gcs.tui.app import run_app

        code = run_app(mission, connect, signing_key, speed, missions_dir)
        if code:
            raise typer.Exit(code)
