"""ArduCopter flight modes on the wire: ``HEARTBEAT.custom_mode`` is the Copter mode number.

Shared by the ground station and the mock (ArduCopter's ``Mode::Number`` in ArduCopter/mode.h).
Mode changes: MAV_CMD_DO_SET_MODE with param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1) and
param2 = the mode number (or the SET_MODE message with the same ``custom_mode``).
HEARTBEAT: type 2 (quadrotor), autopilot 3 (ARDUPILOTMEGA); ``base_mode`` 0x51 disarmed in a
non-GUIDED mode, +0x08 (MAV_MODE_FLAG_GUIDED_ENABLED) in GUIDED, +0x80 (SAFETY_ARMED) armed.
"""

from __future__ import annotations

#: MAV_AUTOPILOT_ARDUPILOTMEGA.
AUTOPILOT_ARDUPILOTMEGA = 3

STABILIZE = 0
ACRO = 1
ALT_HOLD = 2
AUTO = 3
GUIDED = 4
LOITER = 5
RTL = 6
CIRCLE = 7
LAND = 9
DRIFT = 11
SPORT = 13
FLIP = 14
AUTOTUNE = 15
POSHOLD = 16
BRAKE = 17
THROW = 18
AVOID_ADSB = 19
GUIDED_NOGPS = 20
SMART_RTL = 21
FLOWHOLD = 22
FOLLOW = 23
ZIGZAG = 24
SYSTEMID = 25
AUTOROTATE = 26
AUTO_RTL = 27
TURTLE = 28

#: Copter mode number -> name (as MAVProxy / Mission Planner print them).
COPTER_MODES: dict[int, str] = {
    STABILIZE: "STABILIZE",
    ACRO: "ACRO",
    ALT_HOLD: "ALT_HOLD",
    AUTO: "AUTO",
    GUIDED: "GUIDED",
    LOITER: "LOITER",
    RTL: "RTL",
    CIRCLE: "CIRCLE",
    LAND: "LAND",
    DRIFT: "DRIFT",
    SPORT: "SPORT",
    FLIP: "FLIP",
    AUTOTUNE: "AUTOTUNE",
    POSHOLD: "POSHOLD",
    BRAKE: "BRAKE",
    THROW: "THROW",
    AVOID_ADSB: "AVOID_ADSB",
    GUIDED_NOGPS: "GUIDED_NOGPS",
    SMART_RTL: "SMART_RTL",
    FLOWHOLD: "FLOWHOLD",
    FOLLOW: "FOLLOW",
    ZIGZAG: "ZIGZAG",
    SYSTEMID: "SYSTEMID",
    AUTOROTATE: "AUTOROTATE",
    AUTO_RTL: "AUTO_RTL",
    TURTLE: "TURTLE",
}
#: Name -> Copter mode number.
COPTER_MODE_NUMBERS: dict[str, int] = {name: num for num, name in COPTER_MODES.items()}

#: HEARTBEAT.base_mode bits ArduCopter reports: CUSTOM_MODE_ENABLED | STABILIZE | MANUAL_INPUT.
BASE_MODE = 0x51
#: MAV_MODE_FLAG_GUIDED_ENABLED, set in the modes of :data:`POS_CONTROL_MODES`.
GUIDED_FLAG = 0x08
#: MAV_MODE_FLAG_SAFETY_ARMED.
ARMED_FLAG = 0x80

#: GUID_TIMEOUT (s): default and allowed range (ArduCopter Parameters.cpp).
GUID_TIMEOUT_DEFAULT = 3.0
GUID_TIMEOUT_RANGE = (0.1, 5.0)
#: DISARM_DELAY (s) default: auto-disarm this long after landing.
DISARM_DELAY_DEFAULT = 2.0

#: SET_POSITION_TARGET_LOCAL_NED frames GUIDED accepts.
FRAME_LOCAL_NED = 1
FRAME_LOCAL_OFFSET_NED = 7
FRAME_BODY_NED = 8
FRAME_BODY_OFFSET_NED = 9
GUIDED_FRAMES = (FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED)


def copter_mode_name(custom_mode: int) -> str:
    """ArduCopter mode name from HEARTBEAT.custom_mode, e.g. 'GUIDED'; 'MODE<n>' if unknown."""
    return COPTER_MODES.get(int(custom_mode), f"MODE{int(custom_mode)}")


#: Modes whose horizontal position controller runs: ArduCopter sets the GUIDED flag in them
#: (GCS_MAVLink_Copter.cpp base_mode: ``pos_control->is_active_NE()``, master 90700977c553;
#: GUIDED, BRAKE and LAND as recorded in tests/fixtures/sitl).
POS_CONTROL_MODES = (AUTO, GUIDED, LOITER, RTL, CIRCLE, LAND, POSHOLD, BRAKE, AVOID_ADSB,
                     SMART_RTL, FOLLOW, ZIGZAG, AUTO_RTL)


def copter_base_mode(mode: int, armed: bool) -> int:
    """HEARTBEAT.base_mode ArduCopter reports in ``mode`` (0x51, +0x08 in a mode with
    horizontal position control (:data:`POS_CONTROL_MODES`), +0x80 armed)."""
    base = BASE_MODE
    if mode in POS_CONTROL_MODES:
        base |= GUIDED_FLAG
    if armed:
        base |= ARMED_FLAG
    return base
