"""`gcs serve [RUNS_DIR]`: the read-only run browser (docs/web.md) until Ctrl-C / SIGTERM."""

from __future__ import annotations

import signal
import threading
from pathlib import Path

import typer

from gcs.flight_options import web_public_option, web_tiles_option, web_token_option

#: Where `gcs serve` listens unless told (loopback only).
DEFAULT_ADDRESS = "127.0.0.1:8765"


def register(app: typer.Typer) -> None:
    @app.command("serve", short_help="Browse run directories in a read-only web page.")
    def serve(
        runs_dir: Path = typer.Argument(Path("runs"), help="Folder of run directories."),
        web: str = typer.Option(
            DEFAULT_ADDRESS,
            "--web",
            metavar="[HOST:]PORT",
            help="Where to listen (default loopback only).",
        ),
        web_public: bool = web_public_option(),
        web_token: str | None = web_token_option(),
        web_tiles: str | None = web_tiles_option(),
    ) -> None:
        """Serve the run directories under RUNS_DIR: each with its summary, report (the PNGs
        and report.md `gcs report` made) and a replay of its track from telemetry.tlog.
        Read-only: GET only, nothing is written."""
        raise typer.Exit(serve_runs(runs_dir, web, web_public, web_token, web_tiles))


def serve_runs(
    runs_dir: Path, address: str, public: bool, token: str | None, tiles: str | None = None
) -> int:
    """Serve until interrupted; 0 after Ctrl-C/SIGTERM, 2 on a bad folder, address or tile
    URL (:func:`gcs.web.server.check_tiles`)."""
    # lazy: the command module imports its library only when run (gcs --help stays fast)
    from gcs.web.app import build_app
    from gcs.web.live import web_options
    from gcs.web.server import WebError, WebServer

    if not runs_dir.is_dir():
        typer.echo(f"error: {runs_dir}: not a folder", err=True)
        return 2
    try:
        opts = web_options(address, public=public, token=token, runs_root=runs_dir, tiles=tiles)
        server = WebServer(
            build_app(None, runs_dir, token=opts.bind.token, tiles=opts.tiles), opts.bind
        )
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
