"""Pulling one onboard log to a directory: the file name from the log's id, UTC start and the
autopilot's format (PX4 ``.ulg``, ArduPilot ``.bin``); the last log by default."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from gcs.link import LinkError, VehicleLink
from gcs.logs.client import Download, LogClient, LogDownloadError, LogInfo, LogProtocolError

#: HEARTBEAT.autopilot of ArduPilot (its logs are DataFlash .bin)
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
#: after a lockstep flight: how long the station's port stays closed so that the halted mock
#: finds it gone (it probes every 1 s, sitl_mock.lockstep.PROBE_WALL_S) and runs on the wall
#: clock again, streaming its HEARTBEAT (wall s)
LOCKSTEP_GONE_WAIT_S = 2.5


class NoSuchLog(LookupError):
    """The vehicle has no log of that id (or none at all)."""


def log_filename(info: LogInfo, autopilot: int | None) -> str:
    """``log_<id>_<UTC start>.ulg`` (PX4, others) or ``.bin`` (ArduPilot)."""
    ext = ".bin" if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA else ".ulg"
    when = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(info.time_utc)) if info.time_utc else ""
    return f"log_{info.log_id}{'_' + when if when else ''}{ext}"


def choose_log(logs: list[LogInfo], log_id: int | None = None) -> LogInfo:
    """Log ``log_id`` of ``logs`` (oldest first), or by default the last one that is not
    empty (ArduCopter lists the log it has just opened with 0 bytes). NoSuchLog: no logs, no
    such id, or an empty one (nothing to pull)."""
    if not logs:
        raise NoSuchLog("the vehicle has no onboard log")
    if log_id is None:
        full = [x for x in logs if x.size > 0]
        if not full:
            raise NoSuchLog(f"every log of the vehicle is empty ({len(logs)} of 0 bytes)")
        return full[-1]
    info = next((x for x in logs if x.log_id == log_id), None)
    if info is None:
        raise NoSuchLog(f"no log {log_id} (the vehicle has "
                        f"{', '.join(str(x.log_id) for x in logs)})")
    if info.size == 0:
        raise NoSuchLog(f"log {log_id} is empty (0 bytes): nothing to pull")
    return info


def pull_log(link: VehicleLink, out_dir: Path, log_id: int | None = None,
             progress: Callable[[int, int], None] | None = None,
             timeout_s: float = 1.0) -> Download:
    """Download log ``log_id`` (default: the last not empty, :func:`choose_log`) into
    ``out_dir``. NoSuchLog, LogProtocolError (no answer to the list), LogDownloadError (cut
    short: partial kept)."""
    with LogClient(link, timeout_s=timeout_s) as lc:
        info = choose_log(lc.list_logs(), log_id)
        path = Path(out_dir) / log_filename(info, link.telemetry().autopilot)
        return lc.download(info, path, progress)


def pull_after_flight(url: str, run_dir: Path, lockstep: bool = False) -> str:
    """``gcs run --pull-log``: the vehicle's last log into ``run_dir/onboard/``; one line
    saying where it went, or why it did not (never raises for the vehicle's sake). After a
    lockstep flight the mock is first let go to the wall clock (:data:`LOCKSTEP_GONE_WAIT_S`):
    a disarmed vehicle on the ground, its log complete."""
    if lockstep:
        time.sleep(LOCKSTEP_GONE_WAIT_S)
    link = VehicleLink(url)
    try:
        link.start()
        link.wait_heartbeat(10.0)
        d = pull_log(link, run_dir / "onboard")
        return f"onboard log: {d.path} ({d.size} bytes)"
    except (LinkError, LogProtocolError, NoSuchLog) as exc:
        return f"onboard log not pulled: {exc}"
    except LogDownloadError as exc:
        return f"onboard log incomplete: {exc}"
    finally:
        link.close()
