"""What makes the mock PX4 on the wire: identity, mode encoding and the mode-change rules.

The server talks to the autopilot dialect only through :class:`Dialect` (HEARTBEAT fields,
mode names, DO_SET_MODE / SET_MODE, AUTOPILOT_VERSION's software version), so a second dialect
(ArduPilot) can sit beside this one. PX4's tables come from :mod:`mavcommon.px4`:
``custom_mode = (main << 16) | (sub << 24)``; mode changes by MAV_CMD_DO_SET_MODE with
param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = main, param3 = sub.
"""

from __future__ import annotations

import math
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink

from mavcommon.px4 import MODE_OFFBOARD, px4_custom_mode, px4_mode_name

from . import vehicle as V

#: PX4 v1.15.0 official, packed as PX4 does (major<<24 | minor<<16 | patch<<8 | type).
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255
#: MAV_MODE_FLAG bits PX4 SITL reports (custom mode, stabilize, guided, auto) + SAFETY_ARMED.
BASE_MODE = 0x1D
ARMED_FLAG = 0x80


class Dialect(Protocol):
    """The autopilot-specific part of the mock (one implementation per autopilot)."""

    #: MAV_AUTOPILOT of the HEARTBEAT.
    autopilot: int
    #: AUTOPILOT_VERSION.flight_sw_version.
    flight_sw_version: int

    def heartbeat(self, v: V.Vehicle) -> tuple[int, int, int]:
        """(base_mode, custom_mode, system_status) of the vehicle's HEARTBEAT."""
        ...

    def mode_name(self, v: V.Vehicle) -> str:
        """The autopilot's name of the current mode (logs, summary)."""
        ...

    def do_set_mode(self, v: V.Vehicle, p1: float, p2: float, p3: float) -> tuple[int, str]:
        """MAV_CMD_DO_SET_MODE (params 1-3) -> (MAV_RESULT for the ACK, STATUSTEXT reason)."""
        ...

    def set_mode_message(self, v: V.Vehicle, base_mode: int, custom_mode: int) -> None:
        """The (deprecated) SET_MODE message, already checked to target this vehicle."""
        ...


class Px4Dialect:
    """PX4's identity and mode rules (see the module docstring); ACK quirk per MOCK_ACK_QUIRK."""

    autopilot = mavlink.MAV_AUTOPILOT_PX4
    flight_sw_version = FLIGHT_SW_VERSION

    def heartbeat(self, v: V.Vehicle) -> tuple[int, int, int]:
        main, sub = v.mode
        base = BASE_MODE | (ARMED_FLAG if v.armed else 0)
        status = mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY
        return base, px4_custom_mode(main, sub), status

    def mode_name(self, v: V.Vehicle) -> str:
        return px4_mode_name(px4_custom_mode(*v.mode))

    def do_set_mode(self, v: V.Vehicle, p1: float, p2: float, p3: float) -> tuple[int, str]:
        if not (math.isfinite(p1) and int(p1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return V.UNSUPPORTED, "DO_SET_MODE: only custom (PX4) modes supported"
        if not (math.isfinite(p2) and math.isfinite(p3)):
            return V.DENIED, "DO_SET_MODE: main/sub mode not finite"
        result, reason, _changed = v.set_mode(int(p2), int(p3))
        quirk = int(v.params["MOCK_ACK_QUIRK"]) == 1
        if result == V.DENIED and int(p2) == MODE_OFFBOARD[0] and quirk:
            result = V.ACCEPTED  # PX4: ACKed 0, the commander refuses, the mode is unchanged
        return result, reason

    def set_mode_message(self, v: V.Vehicle, base_mode: int, custom_mode: int) -> None:
        if base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            v.set_mode((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
