"""What ``gcs logs list|pull`` does, apart from its command line (:func:`logs_command`): the
vehicle reached over MAVLink (in lockstep if asked), then its onboard logs listed (id, start
UTC, size) or one pulled with a progress bar. Bad input, no vehicle, no such log or an empty
one is :class:`~gcs.terminal.BadInput` (exit 2); a download cut short is FAILED."""

from __future__ import annotations

import enum
import time
from pathlib import Path
from typing import TYPE_CHECKING

from gcs.terminal import BadInput, ExitCode, echo

if TYPE_CHECKING:
    from gcs.link import VehicleLink


class Action(enum.StrEnum):
    LIST = "list"
    PULL = "pull"


def logs_command(action: Action, log_id: int | None, connect: str, out: Path,
                 lockstep: bool) -> ExitCode:
    """LIST the logs of the vehicle at ``connect``, or PULL one (``log_id``; None: the last
    that is not empty) into ``out``."""
    # lazy: gcs --help loads this module (for its Action enum); the command's library only when run
    from gcs.link import LinkError, VehicleLink
    from gcs.link.url import check_connection
    from gcs.logs.client import LogDownloadError, LogProtocolError
    from gcs.logs.pull import NoSuchLog

    if not connect:
        raise BadInput("logs: give --connect URL")
    try:
        link = VehicleLink(check_connection(connect), lockstep=lockstep)
    except (ValueError, LinkError) as exc:
        raise BadInput(f"logs: {exc}") from None
    try:
        link.start()
        link.wait_heartbeat(10.0)
        if lockstep:
            link.engage_lockstep()
        if action is Action.LIST:
            _list(link)
        else:
            _pull(link, out, log_id)
    except (LinkError, LogProtocolError, NoSuchLog) as exc:
        raise BadInput(f"logs: {exc}") from None
    except LogDownloadError as exc:
        echo(f"logs: {exc}", err=True)
        return ExitCode.FAILED
    finally:
        link.close()
    return ExitCode.OK


def _list(link: VehicleLink) -> None:
    """Each log's id, start (UTC) and size, then how many."""
    # lazy: gcs --help loads this module (for its Action enum); the command's library only when run
    from gcs.logs.client import LogClient

    with LogClient(link) as lc:
        found = lc.list_logs()
    for x in found:
        when = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(x.time_utc))
        echo(f"{x.log_id:>4}  {when} UTC  {x.size:>10} bytes")
    echo(f"{len(found)} log(s)")


def _pull(link: VehicleLink, out: Path, log_id: int | None) -> None:
    """One log downloaded into ``out`` with a progress bar; where it went and what it took."""
    # lazy: gcs --help loads this module (for its Action enum); the command's library only when run
    from rich.progress import BarColumn, DownloadColumn, Progress, TransferSpeedColumn

    from gcs.logs.pull import pull_log

    with Progress(*Progress.get_default_columns()[:1], BarColumn(), DownloadColumn(),
                  TransferSpeedColumn(), transient=True) as bar:
        task = bar.add_task("log", total=None)
        d = pull_log(link, out, log_id,
                     lambda n, total: bar.update(task, completed=n, total=total))
    resumed = f", {d.size - d.fetched} resumed" if d.fetched < d.size else ""
    echo(f"{d.path} ({d.size} bytes{resumed}; {d.requests} requests, "
         f"{d.rerequests} for lost packets)")
