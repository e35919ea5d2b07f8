"""The vehicle's stored mission, fence and rally points: pulled into a mission TOML that
``gcs run`` flies, or pushed from a mission file (:mod:`gcs.link.mission_protocol` on the
wire, :mod:`gcs.mission_import.vehicle_items` for the conversion).

A push is built and checked whole before anything is sent (the mission loads, has a
waypoint form, each list fits the protocol's 16-bit count), so a refused mission leaves the
vehicle's lists as they were. The three lists are then uploaded in the order MISSION, FENCE,
RALLY, each replacing the vehicle's list of that type (an empty one clears it).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from controller.geodetic import GeoPoint
from gcs.link import VehicleLink
from gcs.link.mission_protocol import MissionClient, MissionItem, MissionType
from gcs.mission import load_mission, parse_mission
from gcs.mission_import.items import ImportRefused
from gcs.mission_import.toml_out import cap_speeds, to_toml
from gcs.mission_import.vehicle_items import to_imported, to_items

LISTS = (MissionType.MISSION, MissionType.FENCE, MissionType.RALLY)
#: Cruise speed (m/s) of a pulled mission before its first DO_CHANGE_SPEED.
DEFAULT_CRUISE_M_S = 0.8
MAX_COUNT = 0xFFFF


@dataclass
class Pulled:
    """A pulled mission: the TOML text, the warnings, the vehicle's home and list sizes."""

    text: str
    warnings: list[str]
    home: GeoPoint
    counts: dict[MissionType, int] = field(default_factory=dict)


def _home(client: MissionClient) -> GeoPoint:
    lat, lon, alt = client.home()
    return GeoPoint(lat, lon, alt)


def read_lists(link: VehicleLink) -> tuple[GeoPoint, dict[MissionType, list[MissionItem]], bool]:
    """(home, the three lists, whether item 0 is home) of the vehicle on ``link``. Raises
    :class:`gcs.link.mission_protocol.MissionProtocolError`."""
    with MissionClient(link) as mc:
        home = _home(mc)
        return home, {t: mc.download(t) for t in LISTS}, mc.ardupilot


def pull(link: VehicleLink, source: str, name: str | None = None,
         max_speed: float = DEFAULT_CRUISE_M_S, skip_unsupported: bool = False) -> Pulled:
    """The vehicle's lists as a mission TOML (origin: its home). Raises
    MissionProtocolError (the transfer failed), ImportRefused (an item the station does not
    fly, named) or MissionError (the result does not validate)."""
    if not max_speed > 0:
        raise ImportRefused(source, "--max-speed", f"must be > 0 m/s, got {max_speed}")
    home, lists, item0_home = read_lists(link)
    imp = to_imported(source, lists, home, item0_home, min(DEFAULT_CRUISE_M_S, max_speed),
                      skip_unsupported)
    cap_speeds(imp, max_speed)
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", name or "vehicle_mission")[:80] or "vehicle_mission"
    text = to_toml(imp, stem, source).replace("by gcs import", "by gcs mission pull", 1)
    text = text.replace("imported from a mission planner file (gcs import)",
                        "the vehicle's stored mission (gcs mission pull)", 1)
    parse_mission(text, f"{source} (pulled)")
    return Pulled(text, imp.warnings, home, {t: len(v) for t, v in lists.items()})


def build_push(path: Path, home: GeoPoint, home_is_item_zero: bool,
               origin: GeoPoint | None = None) -> dict[MissionType, list[MissionItem]]:
    """The lists a push of mission file ``path`` writes: a local mission (and one whose origin
    is the vehicle's) is placed at the vehicle's ``home``, unless ``origin`` says otherwise.
    Raises MissionError / ExportRefused / ValueError naming the problem; sends nothing."""
    m = load_mission(path, origin or home)
    o = m.origin or origin or home
    lists = to_items(m, o, home, home_is_item_zero)
    for t, items in lists.items():
        if len(items) > MAX_COUNT:
            raise ValueError(f"{len(items)} {t.name} items: the protocol counts at most "
                             f"{MAX_COUNT}")
    return lists


def push(link: VehicleLink, lists: dict[MissionType, list[MissionItem]]) -> dict[MissionType, int]:
    """Upload the three lists (module docstring); the sizes written. Raises
    MissionProtocolError naming the list that failed (the earlier ones are written)."""
    with MissionClient(link) as mc:
        for t in LISTS:
            mc.upload(t, lists[t])
    return {t: len(lists[t]) for t in LISTS}


def vehicle_home_and_style(link: VehicleLink) -> tuple[GeoPoint, bool]:
    """The vehicle's home and whether it numbers home as mission item 0 (ArduPilot)."""
    with MissionClient(link) as mc:
        return _home(mc), mc.ardupilot


def clear(link: VehicleLink) -> None:
    """MISSION_CLEAR_ALL of the three lists."""
    with MissionClient(link) as mc:
        mc.clear(MissionType.ALL)
