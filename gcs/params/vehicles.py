"""Vehicles to read parameters from: one ``--connect`` URL, or every vehicle of a fleet file
(a ``connection = "mock"`` vehicle gets a bundled sitl-mock of its dialect and system id,
started for the read and stopped after it)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from gcs.link import LinkError, VehicleLink
from gcs.link.url import check_connection
from gcs.params.client import ParamClient, ParamProtocolError
from gcs.params.qgc import ParamSet

#: wait for the first HEARTBEAT (wall s)
HEARTBEAT_WAIT_S = 10.0


class VehicleParamsError(RuntimeError):
    """A vehicle could not be reached or did not give its parameters (one line)."""


@dataclass(frozen=True)
class VehicleSource:
    """One vehicle: a label (fleet vehicle name or the URL), its pymavlink connection string
    (or ``None`` for a bundled mock of ``autopilot`` with ``sysid``)."""

    label: str
    url: str | None
    autopilot: str = "px4"
    sysid: int = 1


@contextlib.contextmanager
def open_link(url: str, lockstep: bool = False) -> Iterator[VehicleLink]:
    """A started VehicleLink that heard the vehicle's HEARTBEAT (lockstep engaged when asked);
    VehicleParamsError if none comes."""
    try:
        link = VehicleLink(check_connection(url), lockstep=lockstep)
    except ValueError as exc:
        raise VehicleParamsError(str(exc)) from None
    except LinkError as exc:
        raise VehicleParamsError(f"{url}: {exc}") from None
    try:
        link.start()
        link.wait_heartbeat(HEARTBEAT_WAIT_S)
        if lockstep:
            link.engage_lockstep()
        yield link
    except LinkError as exc:
        raise VehicleParamsError(f"{url}: {exc}") from None
    finally:
        link.close()


@contextlib.contextmanager
def vehicle_url(src: VehicleSource) -> Iterator[str]:
    """The source's URL, starting (and finally stopping) a bundled mock when it has none."""
    if src.url is not None:
        yield src.url
        return
    # lazy: the mock's launcher (pymavlink's common dialect) only for a vehicle without a URL, a
    # fleet's bundled one
    from sitl_mock.launcher import running_mock

    with running_mock(autopilot=src.autopilot, sysid=src.sysid) as handle:
        yield handle.gcs_url


def pull(src: VehicleSource, lockstep: bool = False,
         progress: Callable[[int, int], None] | None = None) -> ParamSet:
    """Every parameter of one vehicle; VehicleParamsError naming it on failure."""
    with vehicle_url(src) as url, open_link(url, lockstep) as link, ParamClient(link) as pc:
        try:
            ps = pc.fetch_all(progress)
        except ParamProtocolError as exc:
            raise VehicleParamsError(f"{src.label}: {exc}") from None
        st = link.telemetry()
        ps.header = [f"Stack: {st.autopilot_name}", f"Pulled by gcs params from {src.label}",
                     f"Integers on the wire: {pc.encoding.value}"]
        return ps


def fleet_sources(path: Path) -> list[VehicleSource]:
    """Every vehicle of a fleet file (MissionError if it is invalid)."""
    # lazy: the fleet package (pydantic) only for a fleet file; `gcs params --connect` and `gcs
    # check --connect` read none
    from gcs.fleet.schema import load_fleet

    fleet = load_fleet(path)
    return [
        VehicleSource(v.name, None if v.bundled else v.connection, v.autopilot, v.sysid)
        for v in fleet.vehicles
    ]
