"""`gcs campaign SPEC.toml`: run a campaign of trials on Ray; table, report and summary.

Exit codes: 0 every trial has a result, none errored, and no u_max violation; 1 some trials
errored or timed out, a u_max violation was recorded, or the run was interrupted (130 for
Ctrl-C); 2 an invalid spec (one line: ``FILE: key.path: what is wrong``), a results table
that belongs to another spec / exists without ``--resume``, or Ray (the ``campaign`` extra)
not installed (one line: how to install it).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import typer

#: The one line `gcs campaign` prints (exit 2) when Ray, an optional extra, is not installed.
RAY_MISSING = ("error: gcs campaign runs its trials on Ray, which is not installed: "
               "pip install 'nmpc-gcs[campaign]'")


def ray_available() -> bool:
    """Whether Ray can be imported (looked up without importing it: Ray takes seconds)."""
    try:
        return importlib.util.find_spec("ray") is not None
    except (ImportError, ValueError):  # a broken or half-removed installation
        return False


def register(app: typer.Typer) -> None:
    @app.command(
        "campaign", short_help="Fly a campaign's trials (sim or mock mode) on Ray; report them."
    )
    def campaign(
        spec: Path = typer.Argument(..., help="Campaign spec (TOML; see campaigns/README.md)."),
        workers: int | None = typer.Option(
            None, "--workers", min=1,
            help="Trials in flight (default: the local CPU count, or the cluster's CPUs).",
        ),
        address: str | None = typer.Option(
            None, "--address", help="An existing Ray cluster (host:port of `ray start --head`); "
            "default: start a local Ray.",
        ),
        out: Path | None = typer.Option(
            None, "--out", help="Output directory (default runs/campaigns/<spec name>)."
        ),
        resume: bool = typer.Option(
            False, "--resume", help="Continue the campaign in --out: skip finished trials."
        ),
        json_out: Path | None = typer.Option(
            None, "--json", help="Write the campaign summary (JSON) to this file."
        ),
        quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
        only: list[str] = typer.Option(
            [], "--only", help="Run just this trial id (repeatable), e.g. to reproduce a row; "
            "its run directory is kept.",
        ),
    ) -> None:
        """Fly SPEC's trials (sim or mock mode) on Ray; write results.sqlite and report.md."""
        if not ray_available():
            typer.echo(RAY_MISSING, err=True)
            raise typer.Exit(2)
        # lazy: the command module imports its library only when run (gcs --help stays fast)
        from campaign.spec import SpecError, load_spec
        from campaign.store import StoreError

        try:
            s = load_spec(spec)
        except SpecError as exc:
            typer.echo(f"invalid campaign spec: {exc}", err=True)
            raise typer.Exit(2) from None
        from campaign.runner import run_campaign, write_json  # lazy: as load_spec above

        out_dir = out if out is not None else Path("runs") / "campaigns" / s.name
        try:
            res = run_campaign(s, out_dir, workers=workers, address=address, resume=resume,
                               show_progress=not quiet, only=set(only) if only else None)
        except (StoreError, ValueError) as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        if json_out is not None:
            write_json(json_out, res)
        sr = "–" if res.success_rate is None else f"{100 * res.success_rate:.1f} %"
        tpm = "–" if res.trials_per_min is None else f"{res.trials_per_min:.1f}"
        typer.echo(
            f"{res.trials} trials: {res.completed} completed within limits, {res.failed} "
            f"failed, {res.errored} errored ({res.timeouts} timeouts), {res.pending} pending; "
            f"success {sr}; u_max violations {res.u_max_violations}; {tpm} trials/min on "
            f"{res.workers} workers", err=True,
        )
        if res.report:
            typer.echo(f"report: {res.report}", err=True)
        print(res.out_dir)
        if res.interrupted:
            raise typer.Exit(130)
        raise typer.Exit(1 if (res.errored or res.u_max_violations) else 0)
