"""PX4: mode names and ``custom_mode`` encoding (from :mod:`mavcommon.px4`), MAV_CMD_DO_SET_MODE
parameters, the telemetry streams the station requests, the OFFBOARD velocity setpoint
(MAV_FRAME_BODY_NED = 8, type_mask 1479: velocity + yaw rate), and PX4's flight sequences:

- arm in Hold (AUTO.LOITER);
- OFFBOARD entry: PX4 refuses OFFBOARD without a recent setpoint, so station-keeping setpoints
  stream for >= 1 s first and keep streaming while the mode command is (re)sent every 1 s
  until a HEARTBEAT confirms it;
- take-off is an offboard climb from the ground (OFFBOARD entry holding the ground position,
  then the engine's climb stream);
- stream loss: PX4's own failsafe leaves OFFBOARD after COM_OF_LOSS_T (then COM_OBL_RC_ACT),
  so the station changes nothing on the vehicle.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from gcs.autopilot.base import (
    Autopilot,
    FlightOps,
    ModeId,
    Prepared,
    TakeoffPlan,
    TargetFn,
    ops_checks,
    register,
)
from gcs.params.offboard import Dialect
from mavcommon import px4

if TYPE_CHECKING:
    from gcs.link.telemetry import TelemetryState

# MAVLink enum values (common.xml), spelled out so this module needs no pymavlink import
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_FRAME_BODY_NED = 8
#: type_mask for velocity + yaw-rate setpoints (ignore position, acceleration, yaw): 0x05C7
VELOCITY_YAWRATE_TYPE_MASK = 1479

MAV_CMD_DO_SET_MODE = 176

# message ids (common.xml)
_ATTITUDE = 30
_LOCAL_POSITION_NED = 32
_EXTENDED_SYS_STATE = 245
_SYS_STATUS = 1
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
    vehicle_stream_failsafe = True
    stream_timeout_param = "COM_OF_LOSS_T"
    notes = (
        "PX4 SITL: the API/offboard link sends to UDP 14540 (--connect udpin:0.0.0.0:14540); "
        "the GCS link to 14550.",
        "Hold is AUTO.LOITER, land AUTO.LAND; setpoints fly in OFFBOARD, which PX4 grants only "
        "while setpoints stream (the station streams >= 1 s before asking).",
        "Take-off: an offboard climb from the ground at the mission's takeoff_speed.",
        "Station killed or stalled: PX4 leaves OFFBOARD after COM_OF_LOSS_T (1 s) and does "
        "COM_OBL_RC_ACT (Hold by default); the station changes no parameter.",
    )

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
            # no HEARTBEAT: PX4 sends it at a fixed 1 Hz and answers a SET_MESSAGE_INTERVAL
            # for it MAV_RESULT_FAILED (mavlink_receiver.cpp set_message_interval)
            # high-rate streams the station does not use (PX4's onboard link sends them at
            # 50 Hz): slowed down so the receive thread stays cheap
            _ATTITUDE_QUATERNION: 1.0,
            _GLOBAL_POSITION_INT: 2.0,
            _VFR_HUD: 1.0,
            _ALTITUDE: 1.0,
            _GPS_RAW_INT: 1.0,
        }

    # ------------------------------------------------------------------ sequences
    def prepare(self, ops: FlightOps) -> Prepared:
        """Read the offboard parameters and check them against the mission (speed limits,
        COM_OF_LOSS_T/COM_OBL_RC_ACT, COM_RCL_EXCEPT: :mod:`gcs.params.offboard`); nothing
        is changed."""
        return Prepared(tuple(ops_checks(ops, Dialect.PX4)))

    def arm(self, ops: FlightOps) -> None:
        """Hold (AUTO.LOITER), then arm, confirmed from HEARTBEAT; refused: the vehicle's
        STATUSTEXTs since the command are the reason."""
        link = ops.link()
        ops.set_mode(self.hold_mode, f"{self.hold_name} (Hold)")
        t_cmd = time.monotonic()
        ok, res = link.arm(True, timeout_wall_s=ops.wall(3.0))
        if not ok:
            why = link.recent_statustext(t_cmd)
            ops.fail(f"arming refused (ACK {res.result_name})" + (f": {why}" if why else ""))

    def lift_off(self, ops: FlightOps, plan: TakeoffPlan) -> None:
        """On the ground: OFFBOARD holding the ground position (the engine then climbs)."""
        ground = np.asarray(plan.ground, dtype=float)
        self.enter_external(ops, lambda _x: ground)

    def enter_external(self, ops: FlightOps, target_fn: TargetFn) -> None:
        """Stream station-keeping setpoints for >= 1 s (vehicle time), then switch to OFFBOARD
        while streaming, re-sending the mode command every 1 s (at most 4 times), and confirm
        it from a HEARTBEAT sent after the command."""
        link = ops.link()
        ops.stream(target_fn, lambda s, x, e: e >= 1.0, 5.0, "pre-stream")
        tries = {"sent_at": -1e9, "n": 0, "hb": link.telemetry().heartbeats}
        params = self.set_mode_params(self.external_mode)

        def offboard_confirmed(st: TelemetryState, x: np.ndarray, elapsed: float) -> bool:
            if st.heartbeats > tries["hb"] and self.in_external(st.custom_mode) and tries["n"]:
                return True
            if elapsed - tries["sent_at"] >= 1.0:  # (re)send the mode command every 1 s
                if tries["n"] >= 4:
                    ops.fail(
                        f"OFFBOARD not confirmed after {tries['n']} requests "
                        f"(vehicle reports {st.mode_name})"
                    )
                tries.update(sent_at=elapsed, n=tries["n"] + 1, hb=st.heartbeats)
                link.send_command_nowait(MAV_CMD_DO_SET_MODE, params)
            return False

        ops.stream(target_fn, offboard_confirmed, 6.0, "OFFBOARD switch")
        ops.emit("offboard", "OFFBOARD confirmed from HEARTBEAT")


def _main_sub(mode: ModeId) -> tuple[int, int]:
    if len(mode) != 2:
        raise ValueError(f"a PX4 mode is (main, sub), got {mode!r}")
    return int(mode[0]), int(mode[1])


PX4 = register(PX4Autopilot())
