"""`gcs serve [RUNS_DIR]`: the read-only run browser (docs/web.md) until Ctrl-C / SIGTERM."""

from __future__ import annotations

import signal
import threading
from pathlib import Path

import typer

#: Where `gcs serve` listens unless told (loopback only).
DEFAULT_ADDRESS = "127.0.0.1:8765"


def register(app: typer.Typer) -> None:
    @app.command("serve", short_help="Browse run directories in a read-only web page.")
    def serve(
        runs_dir: Path = typer.Argument(Path("runs"), help="Folder of run directories."),
        web: str = typer.Option(DEFAULT_ADDRESS, "--web", metavar="[HOST:]PORT",
                                help="Where to listen (default loopback only)."),
        web_public: bool = typer.Option(
            False, "--web-public",
            help="Allow a non-loopback address; the page then needs the token."),
        web_token: str | None = typer.Option(
            None, "--web-token", envvar="GCS_WEB_TOKEN",
            help="Token the page must present (generated when --web-public without one)."),
    ) -> None:
        """Serve the run directories under RUNS_DIR: each with its summary, report (the PNGs
        and report.md `gcs report` made) and a replay of its track from telemetry.tlog.
        Read-only: GET only, nothing is written."""
        raise typer.Exit(serve_runs(runs_dir, web, web_public, web_token))


def serve_runs(runs_dir: Path, address: str, public: bool, token: str | None) -> int:
    """Serve until interrupted; 0 after Ctrl-C/SIGTERM, 2 on a bad folder or address."""
    from gcs.web.app import build_app
    from gcs.web.live import web_options
    from gcs.web.server import WebError, WebServer

    if not runs_dir.is_dir():
        typer.echo(f"error: {runs_dir}: not a folder", err=True)
        return 2
    try:
        opts = web_options(address, public=public, token=token, runs_root=runs_dir)
        server = WebServer(build_app(None, runs_dir, token=opts.bind.token), opts.bind)
        typer.echo(f"run browser (read-only) on {server.start()}  (Ctrl-C stops)", err=True)
    except WebError as exc:
        typer.echo(f"error: {exc}", err=True)
        return 2
    done = threading.Event()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        while not done.wait(0.5) and server.alive:
            pass
    except KeyboardInterrupt:
        pass
    server.stop()
    return 0
