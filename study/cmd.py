"""`gcs reproduce` and `gcs bench`: the study's two commands, thin over :mod:`study.reproduce`
and :mod:`study.bench` (imported when a command runs, so `gcs --help` stays cheap)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import typer


def register(app: typer.Typer) -> None:
    """Add ``reproduce`` and ``bench`` to the gcs CLI."""
    _register_reproduce(app)
    _register_bench(app)


def _register_reproduce(app: typer.Typer) -> None:
    @app.command(
        "reproduce", short_help="Reproduce the paper's study offline (obstacle case) into OUT."
    )
    def reproduce(
        out: Path = typer.Option(Path("results"), "--out", help="Output directory."),
        quick: bool = typer.Option(False, "--quick", help="Much shorter runs (for tests)."),
        solver: str = typer.Option(
            "ipopt", "--solver", help="NMPC back-end: ipopt (converged NLP) or fast (RTI)."
        ),
    ) -> None:
        """Run the paper's study offline (obstacle case, short horizons) into OUT."""
        # lazy: the command module imports its library (and rich) only when run: gcs --help
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        from study.reproduce import run_study

        if solver not in ("ipopt", "fast"):
            typer.echo(f"--solver must be 'ipopt' or 'fast', got {solver!r}", err=True)
            raise typer.Exit(2)
        console = Console()
        with Progress(
            TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/"
            "{task.total}"), TimeElapsedColumn(), console=console, transient=False,
        ) as progress:
            state: dict[str, Any] = {}

            def start(label: str, n: int) -> None:
                state["task"] = progress.add_task(label, total=n)

            def step(k: int, n: int) -> None:
                progress.update(state["task"], completed=k)

            payload = run_study(out, quick=quick, solver=solver, on_run_start=start,
                                on_step=step)
        n_viol = sum(r["u_max_violations"] for r in payload["rows"])
        console.print(
            f"wrote {out / 'results.json'}, {out / 'results.md'} and figures "
            f"({len(payload['rows'])} runs, solver {solver}, {n_viol} input-bound violations)"
        )


def _register_bench(app: typer.Typer) -> None:
    """Add the ``bench`` sub-command to the gcs CLI."""

    @app.command("bench", short_help="Benchmark the NMPC solvers on the paper's obstacle scenario.")
    def bench(
        json_file: Path | None = typer.Option(None, "--json", help="Write the results as JSON."),
        quick: bool = typer.Option(False, "--quick", help="Short run (40 steps, N = 10, 20)."),
        qp_solver: str = typer.Option(
            "riccati", "--qp-solver", help="The fast path's QP solver: riccati | hpipm."
        ),
    ) -> None:
        """Benchmark IPOPT, do-mpc and the fast path on the paper's obstacle scenario."""
        # lazy: the command module imports its library (and logging) only when run: gcs --help
        import logging

        from controller.solvers import QP_SOLVERS
        from study.bench import _finite_tree, render, run_bench

        if qp_solver not in QP_SOLVERS:
            typer.echo(f"error: --qp-solver must be one of {', '.join(QP_SOLVERS)}, "
                       f"got {qp_solver!r}", err=True)
            raise typer.Exit(2)
        from rich.progress import (  # lazy: as the library above
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TimeElapsedColumn,
        )

        logging.getLogger("do_mpc").setLevel(logging.ERROR)
        # do-mpc's import chatter (optional PyTorch feature, numpy-mode notice) is not ours
        warnings.filterwarnings("ignore", message=".*approximateMPC.*")
        warnings.filterwarnings("ignore", category=FutureWarning, module="do_mpc.*")
        warnings.filterwarnings("ignore", category=UserWarning, module="do_mpc.*")
        warnings.filterwarnings("ignore", category=FutureWarning, module="casadi.*")
        with Progress("[progress.description]{task.description}", BarColumn(),
                      MofNCompleteColumn(), TimeElapsedColumn()) as bar:

            def factory(label: str, total: int):
                task = bar.add_task(label, total=total)
                return lambda k, n: bar.update(task, completed=k)

            result = run_bench(quick=quick, progress_factory=factory, qp_solver=qp_solver)
        render(result)
        if not _finite_tree(result):
            typer.echo("warning: the results contain non-finite numbers", err=True)
        if json_file is not None:
            json_file.write_text(json.dumps(result, indent=2))
            typer.echo(f"wrote {json_file}")
