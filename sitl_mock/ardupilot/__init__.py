"""The ArduCopter dialect of the mock (``sitl-mock --autopilot ardupilot``): identity, modes,
arming, GUIDED rules, failsafes, parameters and stream groups of an ArduCopter on the wire.

What it reproduces (behaviour observed on ArduCopter SITL and read in ArduCopter's source:
mode.h, mode_guided.cpp, GCS_MAVLink_Copter.cpp, motors.cpp, Parameters.cpp):

- HEARTBEAT type 2, autopilot 3; ``custom_mode`` = the Copter mode number
  (:mod:`mavcommon.ardupilot`); ``base_mode`` 0x51, +0x08 in GUIDED, +0x80 armed. Boots in
  STABILIZE. DO_SET_MODE param1 = 1, param2 = mode number (or SET_MODE); a refused change
  is ACKed FAILED with "Mode change to X failed: ..." (GUIDED, LOITER, BRAKE, POSHOLD and RTL
  need a position estimate). Modes flown: STABILIZE, ALT_HOLD, GUIDED, LOITER, RTL, LAND,
  POSHOLD, BRAKE (STABILIZE/ALT_HOLD with centred sticks: hold height, zero horizontal
  velocity); the others are refused ("not supported by the mock").
- The EKF "has GPS" ``prearm_s`` simulated seconds after start: before that no
  LOCAL_POSITION_NED / HOME_POSITION is sent and arming is refused (result 4 FAILED,
  "PreArm: ..." STATUSTEXTs). Arming needs an armable mode (not LAND, RTL, BRAKE).
  ARM_DISARM param2 = 2989 forces arming, 21196 forces disarming.
- MAV_CMD_NAV_TAKEOFF (param7 = m above home) when armed, landed and in GUIDED climbs there
  at WPNAV_SPEED_UP; on the ground GUIDED velocity setpoints do nothing.
- SET_POSITION_TARGET_LOCAL_NED only in GUIDED (ignored otherwise, counted); frames 1, 7, 8,
  9 (body frames rotated by heading only, at arrival); a bad frame, a non-finite value, a
  velocity above 100 m/s, a force setpoint with accelerations or a mask without position or
  velocity: GUIDED stops and holds its position. Velocity setpoints are kept GUID_TIMEOUT s,
  then the velocity target becomes zero (no mode change, no STATUSTEXT). Acceleration fields
  are not modelled (velocity/position are tracked without the feed-forward).
- Land detector: landed 1 s after touchdown; LAND (descent LAND_SPEED below LAND_ALT_LOW)
  disarms MOT_SPOOL_TIME after that; in any other mode DISARM_DELAY s landed (also after
  arming without take-off) disarms. GCS failsafe per FS_GCS_ENABLE / FS_GCS_TIMEOUT.
- Parameters with ArduPilot names and units (cm, cm/s), sent C-cast (not bytewise); the
  SRn_* stream groups of link n, REQUEST_DATA_STREAM sets them, SET_MESSAGE_INTERVAL
  overrides single messages.

Frames as in :mod:`sitl_mock.vehicle` (plant ENU/FLU, wire NED/FRD via ``controller.frames``).

Modules (this package re-exports their public names: ``from sitl_mock.ardupilot import
ArduPilotDialect, CopterVehicle``):

* ``dialect``: :class:`ArduPilotDialect`, ArduCopter on the wire (identity, HEARTBEAT, mode
  messages, NAV_TAKEOFF's frames, the summary);
* ``params``: the parameter table (:data:`PARAM_DEFS_ARDUPILOT`) and its wire encoding;
* ``streams``: the SRn_* stream groups, REQUEST_DATA_STREAM and SET_MESSAGE_INTERVAL;
* ``vehicle``: :class:`CopterVehicle`, the mock's plant with ArduCopter's rules, made of
* ``modes`` (modes and arming), ``guided`` (GUIDED: take-off, setpoints, GUID_TIMEOUT),
  ``mode_control`` (what each mode flies) and ``failsafes`` (EKF, land detector, disarm
  timers, GCS failsafe).
"""

from __future__ import annotations

from .dialect import CAPABILITIES, FLIGHT_SW_VERSION, FORCE_ARM_MAGIC, ArduPilotDialect
from .failsafes import LAND_DETECTOR_TRIGGER_S
from .guided import SANE_VELOCITY
from .mode_control import BRAKE_GAIN
from .modes import ARMABLE_MODES, HOLD_MODES, REQUIRES_POSITION, SUPPORTED_MODES
from .params import (
    AP_INT_TYPES,
    PARAM_DEFS_ARDUPILOT,
    PARAM_TYPE_INT8,
    PARAM_TYPE_INT16,
    PARAM_TYPE_INT32,
    PARAM_TYPE_REAL32,
)
from .streams import DATA_STREAMS, SR_DEFAULTS, SR_LINKS, STREAM_GROUPS
from .vehicle import CopterVehicle

__all__ = [
    "AP_INT_TYPES", "ARMABLE_MODES", "ArduPilotDialect", "BRAKE_GAIN", "CAPABILITIES",
    "CopterVehicle", "DATA_STREAMS", "FLIGHT_SW_VERSION", "FORCE_ARM_MAGIC", "HOLD_MODES",
    "LAND_DETECTOR_TRIGGER_S", "PARAM_DEFS_ARDUPILOT", "PARAM_TYPE_INT8", "PARAM_TYPE_INT16",
    "PARAM_TYPE_INT32", "PARAM_TYPE_REAL32", "REQUIRES_POSITION", "SANE_VELOCITY",
    "SR_DEFAULTS", "SR_LINKS", "STREAM_GROUPS", "SUPPORTED_MODES",
]
