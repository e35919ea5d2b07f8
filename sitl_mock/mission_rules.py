"""How each autopilot's mission manager treats the mission protocol, and which items it keeps.

The mock's mission store (:mod:`sitl_mock.mission_store`) runs one state machine; the
differences between PX4 (``src/modules/mavlink/mavlink_mission.cpp``) and ArduPilot
(``libraries/GCS_MAVLink/MissionItemProtocol*.cpp``, ``AP_Mission``) live here as data
(:class:`MissionRules`) and as the two item checks (:func:`check_item`). Written from reading
their behaviour, not their code. Units as on the wire: lat/lon degE7 in ``x``/``y`` (float
MISSION_ITEM: degrees), ``z`` m, timeouts in simulated s.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from mavcommon.mission import (
    FRAME_GLOBAL,
    FRAME_GLOBAL_INT,
    FRAME_GLOBAL_REL,
    FRAME_GLOBAL_REL_INT,
    FRAME_MISSION,
    GLOBAL_FRAMES,
    RELATIVE_FRAMES,
    MissionItem,
    MissionType,
)
from mavcommon.mission import MissionResult as Result


class Style(enum.Enum):
    """Whose mission manager the store behaves as."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"



# MAV_CMD
NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF = 16, 19, 20, 21, 22
FENCE_RETURN, FENCE_VERTEX_INC, FENCE_VERTEX_EXC = 5000, 5001, 5002
FENCE_CIRCLE_INC, FENCE_CIRCLE_EXC, FENCE_HOME_CIRCLE = 5003, 5004, 5005
RALLY_POINT = 5100
FENCE_COMMANDS = frozenset({FENCE_RETURN, FENCE_VERTEX_INC, FENCE_VERTEX_EXC, FENCE_CIRCLE_INC,
                            FENCE_CIRCLE_EXC})
VERTEX_COMMANDS = frozenset({FENCE_VERTEX_INC, FENCE_VERTEX_EXC})

#: PX4: commands taken in a global frame (parse_mavlink_mission_item's first switch).
PX4_GLOBAL_COMMANDS = frozenset({16, 17, 19, 21, 22, 31, 80, 84, 85, 195, 201, 4501}
                                | FENCE_COMMANDS | {RALLY_POINT})
#: PX4: commands taken in MAV_FRAME_MISSION (its second switch).
PX4_MISSION_COMMANDS = frozenset({20, 80, 93, 112, 114, 177, 178, 179, 187, 189, 200, 201, 203,
                                  204, 205, 206, 211, 214, 260, 530, 534, 1000, 1001, 2000,
                                  2001, 2500, 2501, 3000, 42600})
#: ArduCopter: commands AP_Mission stores (a subset of mavlink_int_to_mission_cmd's cases).
AP_COMMANDS = frozenset({16, 17, 18, 19, 20, 21, 22, 30, 31, 82, 92, 93, 94, 112, 113, 114, 115,
                         177, 178, 179, 181, 182, 183, 184, 189, 201, 202, 203, 205, 206, 208,
                         211, 212, 214, 215, 216, 217, 218, 222, 223, 1000, 2000, 2001, 2500,
                         2501, 42600})
#: ArduCopter: commands whose param4 may be NaN (AP_Mission::sanity_check_params).
AP_NAN_P4_OK = frozenset({16, 21, 22, 84, 85})
#: ArduCopter: commands carrying a location (frame checked).
AP_LOCATION_COMMANDS = frozenset({16, 17, 18, 19, 21, 22, 30, 31, 82, 94, 201})


@dataclass(frozen=True)
class MissionRules:
    """One autopilot's mission manager. ``max_items`` per type; ``retry_s`` (the vehicle
    re-requests an item it waits for) and ``timeout_s`` (a transfer with no message from
    the partner for that long is given up) in simulated s."""

    style: Style
    max_items: dict[MissionType, int]
    retry_s: float
    timeout_s: float

    @property
    def px4(self) -> bool:
        return self.style is Style.PX4

    @property
    def home_is_item_zero(self) -> bool:
        """ArduPilot: mission item 0 is home (read back as home whatever was uploaded)."""
        return self.style is Style.ARDUPILOT

    def staged(self, mtype: MissionType) -> bool:
        """An upload of ``mtype`` is kept apart until complete (PX4: every type, in its
        inactive dataman slot; ArduPilot: the fence only). Otherwise the stored list is
        truncated to the new count at MISSION_COUNT and items are written as they arrive."""
        return self.px4 or mtype is MissionType.FENCE


#: PX4 1.15 (mavlink_mission.h: 250 ms retry, 5 s protocol timeout; dataman.h: 500 mission
#: items by the generic Kconfig default, 64 fence points, 32 safe points).
PX4_RULES = MissionRules(
    Style.PX4, {MissionType.MISSION: 500, MissionType.FENCE: 64, MissionType.RALLY: 32},
    retry_s=0.25, timeout_s=5.0)
#: ArduCopter 4.x (MissionItemProtocol: 1 s re-request, 8 s upload timeout). The limits are
#: the mock's (ArduPilot's depend on the board's storage).
ARDUPILOT_RULES = MissionRules(
    Style.ARDUPILOT, {MissionType.MISSION: 700, MissionType.FENCE: 84, MissionType.RALLY: 10},
    retry_s=1.0, timeout_s=8.0)


def check_item(rules: MissionRules, mtype: MissionType, item: MissionItem,
               int_form: bool) -> Result:
    """Whether the autopilot takes ``item`` into a ``mtype`` upload (``int_form``: it came as
    MISSION_ITEM_INT). PX4 checks the frame against the command; ArduPilot checks each
    store's own rules."""
    if rules.px4:
        return _check_px4(mtype, item, int_form)
    if mtype is MissionType.FENCE:
        return _check_ap_fence(item)
    if mtype is MissionType.RALLY:
        return _check_ap_rally(item)
    return _check_ap_mission(item)


def _check_px4(mtype: MissionType, item: MissionItem, int_form: bool) -> Result:
    global_frames = {FRAME_GLOBAL, FRAME_GLOBAL_REL} | (
        {FRAME_GLOBAL_INT, FRAME_GLOBAL_REL_INT} if int_form else set())
    if item.frame in global_frames:
        if item.command not in PX4_GLOBAL_COMMANDS:
            return Result.UNSUPPORTED
    elif item.frame == FRAME_MISSION:
        if item.command not in PX4_MISSION_COMMANDS:
            return Result.UNSUPPORTED
    else:
        return Result.UNSUPPORTED_FRAME
    if mtype is MissionType.MISSION and item.command in FENCE_COMMANDS | {RALLY_POINT}:
        return Result.ERROR  # a fence or rally item in a mission: "hardening" in PX4
    if mtype is MissionType.FENCE and item.command in VERTEX_COMMANDS and \
            int(item.params[0] + 0.5) < 3:
        return Result.ERROR  # "Fence: too few vertices"
    return Result.ACCEPTED


def _check_ap_mission(item: MissionItem) -> Result:
    if item.command not in AP_COMMANDS:
        return Result.UNSUPPORTED
    for i, p in enumerate(item.params):
        if math.isnan(p) and not (i == 3 and item.command in AP_NAN_P4_OK):
            return Result(Result.INVALID_PARAM1 + i)
    if item.command in AP_LOCATION_COMMANDS and item.frame not in GLOBAL_FRAMES | {FRAME_MISSION}:
        return Result.UNSUPPORTED_FRAME
    return Result.ACCEPTED


def _check_ap_fence(item: MissionItem) -> Result:
    if item.frame not in GLOBAL_FRAMES:
        return Result.UNSUPPORTED_FRAME
    if not math.isfinite(item.params[0]):
        return Result.INVALID_PARAM1
    if item.command not in FENCE_COMMANDS | {FENCE_HOME_CIRCLE}:
        return Result.UNSUPPORTED
    if item.command in VERTEX_COMMANDS and not 0 <= item.params[0] <= 255:
        return Result.INVALID_PARAM1
    return Result.ACCEPTED


def _check_ap_rally(item: MissionItem) -> Result:
    if item.command != RALLY_POINT:
        return Result.UNSUPPORTED
    if item.frame not in RELATIVE_FRAMES:
        return Result.UNSUPPORTED_FRAME
    if abs(item.x) > 900_000_000:
        return Result.INVALID_PARAM5_X
    if abs(item.y) > 1_800_000_000:
        return Result.INVALID_PARAM6_Y
    if not -32768 <= item.z <= 32767:
        return Result.INVALID_PARAM7
    return Result.ACCEPTED


def fence_consistent(items: list[MissionItem]) -> bool:
    """ArduPilot's check when a fence upload completes: every polygon is a run of at least
    3 vertices of the same command, each carrying the run's length in param1."""
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in VERTEX_COMMANDS:
            n = int(it.params[0])
            run = items[i:i + n]
            if n < 3 or len(run) < n or any(
                    r.command != it.command or int(r.params[0]) != n for r in run):
                return False
            i += n
        else:
            i += 1
    return True
