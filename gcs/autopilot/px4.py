"""PX4 at the link level: mode names and ``custom_mode`` encoding (from :mod:`mavcommon.px4`),
MAV_CMD_DO_SET_MODE parameters, the telemetry streams the station requests, and the OFFBOARD
velocity setpoint (MAV_FRAME_BODY_NED = 8, type_mask 1479: velocity + yaw rate).
"""

from __future__ import annotations

from gcs.autopilot.base import Autopilot, ModeId, register
from mavcommon import px4

# MAVLink enum values (common.xml), spelled out so this module needs no pymavlink import
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_FRAME_BODY_NED = 8
#: type_mask for velocity + yaw-rate setpoints (ignore position, acceleration, yaw): 0x05C7
VELOCITY_YAWRATE_TYPE_MASK = 1479

# message ids (common.xml)
_ATTITUDE = 30
_LOCAL_POSITION_NED = 32
_EXTENDED_SYS_STATE = 245
_SYS_STATUS = 1
_HEARTBEAT = 0
_ATTITUDE_QUATERNION = 31
_GLOBAL_POSITION_INT = 33
_VFR_HUD = 74
_ALTITUDE = 141
_GPS_RAW_INT = 24

#: PX4 compares main and sub mode: the low 16 bits of custom_mode are unused
_MODE_MASK = 0xFFFF0000


class PX4Autopilot(Autopilot):
    """PX4 (HEARTBEAT.autopilot 12); modes are ``(main, sub)`` pairs."""

    name = "PX4"
    mav_autopilot = MAV_AUTOPILOT_PX4
    external_mode = px4.MODE_OFFBOARD
    hold_mode = px4.MODE_HOLD
    land_mode = px4.MODE_LAND
    setpoint_frame = MAV_FRAME_BODY_NED
    setpoint_type_mask = VELOCITY_YAWRATE_TYPE_MASK

    def mode_name(self, custom_mode: int) -> str:
        return px4.px4_mode_name(custom_mode)

    def custom_mode(self, mode: ModeId) -> int:
        main, sub = _main_sub(mode)
        return px4.px4_custom_mode(main, sub)

    def in_mode(self, custom_mode: int, mode: ModeId) -> bool:
        return (int(custom_mode) & _MODE_MASK) == self.custom_mode(mode)

    def set_mode_params(self, mode: ModeId) -> tuple[float, float, float]:
        main, sub = _main_sub(mode)
        return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)

    def telemetry_rates(self, state_rate_hz: float) -> dict[int, float]:
        fast = float(state_rate_hz)
        return {
            _ATTITUDE: fast,
            _LOCAL_POSITION_NED: fast,
            _EXTENDED_SYS_STATE: 5.0,
            _SYS_STATUS: 2.0,
            _HEARTBEAT: 2.0,
            # high-rate streams the station does not use (PX4's onboard link sends them at
            # 50 Hz): slowed down so the receive thread stays cheap
            _ATTITUDE_QUATERNION: 1.0,
            _GLOBAL_POSITION_INT: 2.0,
            _VFR_HUD: 1.0,
            _ALTITUDE: 1.0,
            _GPS_RAW_INT: 1.0,
        }


def _main_sub(mode: ModeId) -> tuple[int, int]:
    if len(mode) != 2:
        raise ValueError(f"a PX4 mode is (main, sub), got {mode!r}")
    return int(mode[0]), int(mode[1])


PX4 = register(PX4Autopilot())
