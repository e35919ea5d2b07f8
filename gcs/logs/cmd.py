"""``gcs logs list|pull``: the vehicle's onboard flight logs over MAVLink. Thin over
:mod:`gcs.logs` (the library modules never import typer)."""

from __future__ import annotations

import enum
import time
from pathlib import Path

import typer


class Action(enum.StrEnum):
    LIST = "list"
    PULL = "pull"


def _fail(message: str, code: int = 2) -> typer.Exit:
    typer.echo(message, err=True)
    return typer.Exit(code)


def register(app: typer.Typer) -> None:
    @app.command("logs", short_help="The vehicle's onboard flight logs: list or pull them.")
    def logs(
        action: Action = typer.Argument(..., help="list or pull."),
        log_id: int = typer.Argument(None, help="pull: the log's id (default: the last "
                                     "that is not empty)."),
        connect: str = typer.Option("", "--connect", help="The vehicle (pymavlink connection "
                                    "string, e.g. udpin:0.0.0.0:14540)."),
        out: Path = typer.Option(Path("."), "--out", help="pull: the directory."),
        lockstep: bool = typer.Option(False, "--lockstep", help="The vehicle is a "
                                      "sitl-mock --lockstep."),
    ) -> None:
        """The vehicle's onboard flight logs (PX4 ULog .ulg, ArduPilot DataFlash .bin) over
        the MAVLink log protocol.

        LIST prints each log's id, start (UTC) and size. PULL [ID] downloads one (by
        default the last that is not empty) into --out with a progress bar, asking again
        for what a lossy link dropped; a download cut short leaves NAME.partial (exit 1) and
        the next pull of the same log resumes it. No vehicle, no such log, an empty log: exit 2."""
        from rich.progress import BarColumn, DownloadColumn, Progress, TransferSpeedColumn

        from gcs.link import LinkError, VehicleLink
        from gcs.logs.client import LogClient, LogDownloadError, LogProtocolError
        from gcs.logs.pull import NoSuchLog, pull_log

        if not connect:
            raise _fail("logs: give --connect URL")
        link = VehicleLink(connect, lockstep=lockstep)
        try:
            link.start()
            link.wait_heartbeat(10.0)
            if lockstep:
                link.engage_lockstep()
            if action is Action.LIST:
                with LogClient(link) as lc:
                    found = lc.list_logs()
                for x in found:
                    when = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(x.time_utc))
                    typer.echo(f"{x.log_id:>4}  {when} UTC  {x.size:>10} bytes")
                typer.echo(f"{len(found)} log(s)")
                return
            with Progress(*Progress.get_default_columns()[:1], BarColumn(), DownloadColumn(),
                          TransferSpeedColumn(), transient=True) as bar:
                task = bar.add_task("log", total=None)
                d = pull_log(link, out, log_id,
                             lambda n, total: bar.update(task, completed=n, total=total))
            resumed = f", {d.size - d.fetched} resumed" if d.fetched < d.size else ""
            typer.echo(f"{d.path} ({d.size} bytes{resumed}; {d.requests} requests, "
                       f"{d.rerequests} for lost packets)")
        except (LinkError, LogProtocolError, NoSuchLog) as exc:
            raise _fail(f"logs: {exc}") from None
        except LogDownloadError as exc:
            raise _fail(f"logs: {exc}", 1) from None
        finally:
            link.close()
