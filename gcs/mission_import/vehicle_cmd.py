"""``gcs mission pull|push|clear CONNECTION``: the vehicle's stored mission, fence and rally
points over the MAVLink mission protocol. Thin over :mod:`gcs.mission_import.vehicle`.

Exit codes: 0 done; 2 bad input or no vehicle (one line naming the problem; a refused push
sends nothing); 1 the vehicle refused or stopped answering during a transfer.
"""

from __future__ import annotations

import enum
from pathlib import Path

import typer


class Action(enum.StrEnum):
    PULL = "pull"
    PUSH = "push"
    CLEAR = "clear"


def _fail(message: str, code: int = 2) -> typer.Exit:
    typer.echo(message, err=True)
    return typer.Exit(code)


def _pull(connection: str, out: Path | None, lockstep: bool, max_speed: float,
          skip_unsupported: bool) -> None:
    # lazy: the command module imports its library only when run (gcs --help stays fast)
    from gcs.link.mission_protocol import MissionProtocolError
    from gcs.mission import MissionError
    from gcs.mission_import.items import ImportRefused
    from gcs.mission_import.vehicle import pull
    from gcs.params.vehicles import VehicleParamsError, open_link

    dest = out or Path("vehicle_mission.toml")
    try:
        with open_link(connection, lockstep) as link:
            got = pull(link, connection, dest.stem, max_speed, skip_unsupported)
    except VehicleParamsError as exc:
        raise _fail(f"mission pull: {exc}") from None
    except MissionProtocolError as exc:
        raise _fail(f"mission pull: {connection}: {exc}", 1) from None
    except (ImportRefused, MissionError) as exc:
        raise _fail(f"mission pull refused: {exc}") from None
    for w in got.warnings:
        typer.echo(f"WARNING: {w}", err=True)
    dest.write_text(got.text, encoding="utf-8")
    c = got.counts
    typer.echo(f"pulled {c[0]} mission, {c[1]} fence, {c[2]} rally item(s); home "
               f"{got.home.lat:.7f}, {got.home.lon:.7f}, {got.home.alt:.2f} m AMSL")
    typer.echo(f"wrote {dest} (fly it with: gcs run {dest})")


def _push(connection: str, mission: Path | None, lockstep: bool, origin: str) -> None:
    # lazy: the command module imports its library only when run (gcs --help stays fast)
    from gcs.geo_origin import parse_origin_arg
    from gcs.link.mission_protocol import MissionProtocolError
    from gcs.mission import MissionError
    from gcs.mission_import.export import ExportRefused
    from gcs.mission_import.vehicle import build_push, push, vehicle_home_and_style
    from gcs.params.vehicles import VehicleParamsError, open_link

    if mission is None:
        raise _fail("mission push: give the mission file: gcs mission push CONNECTION FILE")
    try:
        o = parse_origin_arg(origin) if origin else None
    except ValueError as exc:
        raise _fail(f"mission push refused: --origin: {exc}") from None
    try:
        with open_link(connection, lockstep) as link:
            try:
                home, item0_home = vehicle_home_and_style(link)
                lists = build_push(mission, home, item0_home, o)
            except (MissionError, ExportRefused, ValueError) as exc:
                raise _fail(f"mission push refused: {mission}: {exc}; nothing sent") from None
            counts = push(link, lists)
    except VehicleParamsError as exc:
        raise _fail(f"mission push: {exc}; nothing sent") from None
    except MissionProtocolError as exc:
        raise _fail(f"mission push: {connection}: {exc}", 1) from None
    typer.echo(f"pushed {counts[0]} mission, {counts[1]} fence, {counts[2]} rally item(s) "
               f"to {connection}")


def _clear(connection: str, lockstep: bool) -> None:
    # lazy: the command module imports its library only when run (gcs --help stays fast)
    from gcs.link.mission_protocol import MissionProtocolError
    from gcs.mission_import.vehicle import clear
    from gcs.params.vehicles import VehicleParamsError, open_link

    try:
        with open_link(connection, lockstep) as link:
            clear(link)
    except VehicleParamsError as exc:
        raise _fail(f"mission clear: {exc}") from None
    except MissionProtocolError as exc:
        raise _fail(f"mission clear: {connection}: {exc}", 1) from None
    typer.echo(f"cleared the mission, fence and rally points of {connection}")


def register(app: typer.Typer) -> None:
    @app.command("mission", short_help="The vehicle's stored mission: pull, push or clear.")
    def mission_cmd(
        action: Action = typer.Argument(..., help="pull, push or clear."),
        connection: str = typer.Argument(..., help="The vehicle (pymavlink connection string, "
                                         "e.g. udpin:0.0.0.0:14550)."),
        mission: Path = typer.Argument(None, help="push: the mission file (TOML)."),
        out: Path = typer.Option(None, "--out", "-o", help="pull: write here (default "
                                 "vehicle_mission.toml)."),
        origin: str = typer.Option("", "--origin", help="push: LAT,LON,ALT (m AMSL) for a "
                                   "local-ENU mission (default: the vehicle's home)."),
        max_speed: float = typer.Option(0.8, "--max-speed", help="pull: cap every leg's "
                                        "speed (m/s) at this."),
        skip_unsupported: bool = typer.Option(False, "--skip-unsupported", help="pull: leave "
                                              "out items the station cannot fly (a warning "
                                              "each) instead of refusing."),
        lockstep: bool = typer.Option(False, "--lockstep", help="The vehicle is a "
                                      "sitl-mock --lockstep."),
    ) -> None:
        """The vehicle's mission, fence and rally points over the MAVLink mission protocol
        (docs/missions-geo.md). pull writes a geographic mission TOML (origin: the vehicle's
        home) that gcs run flies; push uploads a mission file's take-off, waypoints, speeds,
        landing, fences and rally points (replacing the vehicle's three lists); clear empties
        them. Exit 2 on bad input (nothing sent), 1 when the vehicle refuses a transfer."""
        if action is Action.PULL:
            _pull(connection, out, lockstep, max_speed, skip_unsupported)
        elif action is Action.PUSH:
            _push(connection, mission, lockstep, origin)
        else:
            _clear(connection, lockstep)
