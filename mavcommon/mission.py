"""The MAVLink mission protocol's vocabulary, shared by the station
(:mod:`gcs.link.mission_protocol`) and the mock's mission store (:mod:`sitl_mock.mission_store`):
the list types, the MISSION_ACK results, the frames, and one item as it travels.

Units as on the wire: ``x``/``y`` degE7 in a global frame (the integers of param5/param6 in
MAV_FRAME_MISSION; a float MISSION_ITEM carries degrees), ``z`` m per the frame.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any


class MissionType(enum.IntEnum):
    """MAV_MISSION_TYPE of the three lists (ALL: MISSION_CLEAR_ALL of every list)."""

    MISSION = 0
    FENCE = 1
    RALLY = 2
    ALL = 255


class MissionResult(enum.IntEnum):
    """MAV_MISSION_RESULT (the MISSION_ACK ``type``)."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


# MAV_FRAME
FRAME_GLOBAL, FRAME_MISSION, FRAME_GLOBAL_REL = 0, 2, 3
FRAME_GLOBAL_INT, FRAME_GLOBAL_REL_INT, FRAME_TERRAIN, FRAME_TERRAIN_INT = 5, 6, 10, 11
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
RELATIVE_FRAMES = frozenset({FRAME_GLOBAL_REL, FRAME_GLOBAL_REL_INT})


@dataclass(frozen=True)
class MissionItem:
    """One item: MAV_CMD ``command``, MAV_FRAME ``frame``, ``params`` p1..p4, ``x``/``y``
    (degE7 in a global frame; the integers of p5/p6 in MAV_FRAME_MISSION), ``z`` (m)."""

    command: int
    frame: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float
    autocontinue: int = 1

    @property
    def lat(self) -> float:
        """Latitude, degrees (a global frame)."""
        return self.x / 1e7

    @property
    def lon(self) -> float:
        """Longitude, degrees (a global frame)."""
        return self.y / 1e7


def item_from_message(m: Any) -> MissionItem:
    """A received MISSION_ITEM_INT, or a float MISSION_ITEM (degrees, made degE7; MAV_FRAME_
    MISSION's p5/p6 kept as integers), as a :class:`MissionItem`."""
    x, y = m.x, m.y
    if m.get_type() == "MISSION_ITEM":
        scale = 1.0 if int(m.frame) == FRAME_MISSION else 1e7
        x, y = round(x * scale), round(y * scale)
    return MissionItem(int(m.command), int(m.frame),
                       (float(m.param1), float(m.param2), float(m.param3), float(m.param4)),
                       int(x), int(y), float(m.z), int(m.autocontinue))
