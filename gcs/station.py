"""The terminal station started from the command line (`gcs fly [MISSION]`, `gcs run MISSION`
without ``--headless``): the arguments checked, then the mission's station
(:func:`gcs.tui.app.run_app`) or, for a fleet file, the fleet station
(:func:`gcs.fleet.console.fleet_command`) until the operator quits."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.terminal import BadInput

#: --speed range the station accepts: the bundled mock's own (sitl-mock --speed, 0.01..1000),
#: or with --connect the vehicle's speed factor (SITL lockstep).
SPEED_MIN, SPEED_MAX = 0.01, 1000.0


@dataclass(frozen=True)
class StationRequest:
    """What the station opens on: ``mission`` (a mission or fleet file; None: the picker over
    ``missions_dir``), ``connect`` (vehicle URL; None: the bundled sitl-mock),
    ``signing_key`` (passphrase file), ``speed`` (vehicle time / wall time), ``mock_option``
    (``--mock-option KEY=VALUE`` items, bundled mock only), ``web`` (a checked
    :class:`gcs.web.live.WebOptions`: the read-only live view beside the station, or None)."""

    mission: Path | None
    connect: str | None
    signing_key: Path | None
    speed: float
    missions_dir: Path = Path("missions")
    mock_option: list[str] = field(default_factory=list)
    web: Any = None


def open_station(req: StationRequest) -> int:
    """Check ``req`` (:class:`BadInput`, one line, nothing started; a ``runs`` directory that
    cannot be written refused too), then run the station until the operator quits; returns
    its exit code."""
    # lazy: gcs --help loads this module (flight_options takes its speed limits); the station only
    # when run
    from gcs.bundled_mock import mock_options

    if req.signing_key is not None and not req.signing_key.is_file():
        raise BadInput(f"--signing-key: {req.signing_key}: no such file")
    if req.mission is not None and not req.mission.is_file():
        raise BadInput(f"MISSION: {req.mission}: no such file")
    if not SPEED_MIN <= req.speed <= SPEED_MAX:
        raise BadInput(f"--speed: {req.speed:g} outside {SPEED_MIN:g}..{SPEED_MAX:g}")
    if req.connect is not None and req.mock_option:
        raise BadInput("--mock-option: applies to the bundled mock only, not with --connect")
    try:
        opts = mock_options(list(req.mock_option))
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    # lazy: gcs --help loads this module (flight_options takes its speed limits); the station only
    # when run
    from gcs.fleet import is_fleet_document

    if req.mission is not None and is_fleet_document(req.mission):  # a fleet: gcs.fleet.tui
        # lazy: gcs --help loads this module (flight_options takes its speed limits); the station
        # only when run
        from gcs.fleet.console import FleetRequest, fleet_command

        return fleet_command(req.mission, FleetRequest(
            headless=False, connect=req.connect, out=None, speed=req.speed,
            signing_key=req.signing_key, quiet=False, mock_options=opts, web=req.web))
    # lazy: gcs --help loads this module (flight_options takes its speed limits); the station only
    # when run
    from gcs.record import check_run_dir
    from gcs.tui.app import run_app

    check_run_dir(Path("runs"), "runs directory")  # where the station's flight records go

    return int(run_app(req.mission, req.connect, req.signing_key, req.speed, req.missions_dir,
                       opts, web=req.web) or 0)
