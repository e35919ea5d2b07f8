"""`gcs report RUN_DIR`: thin over :func:`gcs.report.make_report` (and the fleet's)."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("report", short_help="Plots (PNG) and report.md for a run directory.")
    def report(
        run_dir: Path = typer.Argument(..., help="Run directory written by `gcs run`."),
    ) -> None:
        """Plots (PNG) and report.md for a run directory (a fleet's: one top view of all)."""
        # lazy: the command module imports its library only when run (gcs --help stays fast)
        from gcs.fleet.report import is_fleet_run, make_fleet_report
        from gcs.report import ReportError, make_report

        try:
            out = make_fleet_report(run_dir) if is_fleet_run(run_dir) else make_report(run_dir)
        except ReportError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        typer.echo(str(out))
