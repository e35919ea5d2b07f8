"""`gcs import FILE` (QGC .plan / WPL .waypoints -> mission TOML) and `gcs export MISSION`
(mission -> .plan). Exit 2 with ``FILE: item N: reason`` on anything that cannot be flown;
nothing is flown by either command."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:  # the importers load when a command runs: `gcs --help` stays cheap
    from controller.geodetic import GeoPoint


def _origin_arg(text: str) -> str | GeoPoint:
    if text in ("planned-home", "first"):
        return text
    # lazy: the command module imports its library only when run (gcs --help stays fast)
    from gcs.geo_origin import parse_origin_arg

    return parse_origin_arg(text)


def import_file(path: Path, origin: str = "planned-home", skip_unsupported: bool = False,
                max_speed: float = 0.8, name: str | None = None) -> tuple[str, list[str]]:
    """The mission TOML text for planner file ``path`` and the warnings; raises
    ImportRefused (or MissionError if the result does not validate) naming what is wrong."""
    # lazy: the command module imports its library only when run (gcs --help stays fast)
    from gcs.mission import parse_mission
    from gcs.mission_import.formats import read_plan, read_wpl
    from gcs.mission_import.items import ImportRefused
    from gcs.mission_import.toml_out import cap_speeds, to_toml

    try:
        o = _origin_arg(origin)
    except ValueError as exc:
        raise ImportRefused(str(path), "--origin", str(exc)) from None
    try:
        head = path.read_text(encoding="utf-8", errors="replace")[:64]
    except OSError as exc:
        raise ImportRefused(str(path), "", f"cannot read: {exc.strerror or exc}") from None
    if head.startswith("QGC WPL"):
        imp = read_wpl(path, o, skip_unsupported, max_speed)
    else:
        imp = read_plan(path, o, skip_unsupported)
    if not max_speed > 0:
        raise ImportRefused(str(path), "--max-speed", f"must be > 0 m/s, got {max_speed}")
    cap_speeds(imp, max_speed)
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", name or path.stem)[:80] or "imported"
    text = to_toml(imp, stem, path.name)
    parse_mission(text, f"{path} (imported)")  # the station's own validation, same words
    return text, imp.warnings


def register(app: typer.Typer) -> None:
    @app.command("import", short_help="Mission planner file (.plan, .waypoints) -> mission TOML.")
    def import_cmd(
        file: Path = typer.Argument(..., help="QGroundControl .plan or WPL .waypoints file."),
        out: Path = typer.Option(None, "--out", "-o", help="Write here (default: FILE.toml)."),
        origin: str = typer.Option(
            "planned-home", "--origin",
            help="planned-home (the plan's home / WPL line 0), first (the first item) or "
            "LAT,LON,ALT (m AMSL)."),
        skip_unsupported: bool = typer.Option(
            False, "--skip-unsupported",
            help="Leave out items the station cannot fly (a warning each) instead of refusing."),
        max_speed: float = typer.Option(
            0.8, "--max-speed", help="Cap every leg's speed (m/s) at this (a warning says so)."),
    ) -> None:
        """Convert FILE to a geographic mission TOML (docs/missions-geo.md); exit 2 naming
        the file, item and reason for anything the station cannot fly."""
        # lazy: the command module imports its library only when run (gcs --help stays fast)
        from gcs.mission import MissionError
        from gcs.mission_import.items import ImportRefused

        try:
            text, warnings = import_file(file, origin, skip_unsupported, max_speed)
        except (ImportRefused, MissionError) as exc:
            typer.echo(f"import refused: {exc}", err=True)
            raise typer.Exit(2) from None
        for w in warnings:
            typer.echo(f"WARNING: {w}", err=True)
        dest = out or file.with_suffix(".toml")
        dest.write_text(text, encoding="utf-8")
        typer.echo(f"wrote {dest} (check it with: gcs check {dest})")

    @app.command("export", short_help="Mission TOML -> QGroundControl .plan.")
    def export_cmd(
        mission: Path = typer.Argument(..., help="Mission file (TOML)."),
        out: Path = typer.Option(None, "--out", "-o", help="Write here (default: MISSION.plan)."),
        origin: str = typer.Option(
            "", "--origin", help="LAT,LON,ALT (m AMSL): the origin of a local-ENU mission, or "
            "the vehicle's for an [origin] source = ... mission."),
    ) -> None:
        """Write MISSION as a .plan QGroundControl opens (take-off, waypoints, speed changes,
        landing, fences, rally points); exit 2 if it has no such form."""
        # lazy: the command module imports its library only when run (gcs --help stays fast)
        from gcs.geo_origin import parse_origin_arg
        from gcs.mission import MissionError, load_mission
        from gcs.mission_import.export import ExportRefused, to_plan

        try:
            o = parse_origin_arg(origin) if origin else None
            m = load_mission(mission, o)
            doc = to_plan(m, o)
        except (MissionError, ExportRefused, ValueError) as exc:
            typer.echo(f"export refused: {mission}: {exc}", err=True)
            raise typer.Exit(2) from None
        dest = out or mission.with_suffix(".plan")
        dest.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        typer.echo(f"wrote {dest}")
