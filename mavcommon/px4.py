"""PX4 custom modes on the wire: ``HEARTBEAT.custom_mode = (main << 16) | (sub << 24)``.

Shared by the ground station and the mock (PX4's commander_state / px4_custom_mode.h values).
"""

from __future__ import annotations

# PX4 custom modes: custom_mode = (main << 16) | (sub << 24)
PX4_MAIN_MODES = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
    9: "AUTO",
}
PX4_AUTO_SUB_MODES = {
    1: "READY",
    2: "TAKEOFF",
    3: "LOITER",
    4: "MISSION",
    5: "RTL",
    6: "LAND",
    7: "RTGS",
    8: "FOLLOW_TARGET",
    9: "PRECLAND",
    10: "VTOL_TAKEOFF",
}
#: (main, sub) for the modes the runner uses.
MODE_OFFBOARD = (6, 0)
MODE_HOLD = (4, 3)  # AUTO.LOITER
MODE_LAND = (4, 6)  # AUTO.LAND


def px4_mode_name(custom_mode: int) -> str:
    """PX4 mode name from HEARTBEAT.custom_mode, e.g. 'OFFBOARD', 'AUTO.LOITER'."""
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    name = PX4_MAIN_MODES.get(main, f"MODE{main}")
    if main == 4:
        return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, str(sub))}"
    return name


def px4_custom_mode(main: int, sub: int) -> int:
    """HEARTBEAT.custom_mode value of a PX4 (main, sub) mode."""
    return (main << 16) | (sub << 24)
