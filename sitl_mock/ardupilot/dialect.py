"""ArduCopter on the wire: the dialect the mock's server talks through (identity, HEARTBEAT
modes, DO_SET_MODE and SET_MODE, NAV_TAKEOFF's frames, GPS health, the summary's ArduPilot
section); parameters (:mod:`sitl_mock.ardupilot.params`) and streams
(:mod:`sitl_mock.ardupilot.streams`) are its two mixins.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from controller.model import QuadModel
from mavcommon import ardupilot as ap

from .. import vehicle as V
from ..mission_rules import ARDUPILOT_RULES
from ..params import ParamStore
from .params import PARAM_DEFS_ARDUPILOT, ParamWire
from .streams import StreamGroups
from .vehicle import CopterVehicle

if TYPE_CHECKING:
    from ..links import Link

#: ArduCopter 4.6.0 official, packed as ArduPilot does (major<<24 | minor<<16 | patch<<8 | type).
FLIGHT_SW_VERSION = (4 << 24) | (6 << 16) | (0 << 8) | 255
#: AUTOPILOT_VERSION.capabilities: as ArduCopter (parameters C-cast, not bytewise).
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMPASS_CALIBRATION
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
#: ARM_DISARM param2 that forces arming (ArduPilot's magic_force_arm_value).
FORCE_ARM_MAGIC = 2989


class ArduPilotDialect(ParamWire, StreamGroups):
    """ArduCopter on the wire (see the module docstring); ``prearm_s``: simulated s after
    start until the EKF has GPS (default 3; a real SITL needs about 30)."""

    name = "ardupilot"
    autopilot = ap.AUTOPILOT_ARDUPILOTMEGA
    flight_sw_version = FLIGHT_SW_VERSION
    capabilities = CAPABILITIES
    force_magic = FORCE_ARM_MAGIC
    param_defs = PARAM_DEFS_ARDUPILOT
    data_streams = True
    sysid_param = "SYSID_THISMAV"
    mission_rules = ARDUPILOT_RULES

    def __init__(self, prearm_s: float = 3.0) -> None:
        if not (math.isfinite(prearm_s) and prearm_s >= 0):
            raise ValueError(f"prearm_s must be >= 0 s, got {prearm_s}")
        self.prearm_s = float(prearm_s)
        self.vehicle: CopterVehicle | None = None
        self.links: list[Link] = []
        self.params: ParamStore | None = None
        #: per link index: message ids with an explicit SET_MESSAGE_INTERVAL
        self.explicit: dict[int, set[int]] = {}

    def make_vehicle(self, nominal: QuadModel, params: ParamStore, plant: V.PlantOptions,
                     physics_hz: float) -> V.Vehicle:
        self.vehicle = CopterVehicle(nominal, params, plant, physics_hz, self.prearm_s)
        return self.vehicle

    def heartbeat(self, v: V.Vehicle) -> tuple[int, int, int]:
        mode = int(v.mode)  # type: ignore[arg-type]
        status = mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY
        return ap.copter_base_mode(mode, v.armed), mode, status

    def mode_name(self, v: V.Vehicle) -> str:
        return ap.copter_mode_name(int(v.mode))  # type: ignore[arg-type]

    def do_set_mode(self, v: V.Vehicle, p1: float, p2: float, p3: float) -> tuple[int, str]:
        if not (math.isfinite(p1) and int(p1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return V.UNSUPPORTED, "DO_SET_MODE: only custom (Copter) modes supported"
        if not math.isfinite(p2):
            return V.FAILED, "DO_SET_MODE: mode number not finite"
        assert isinstance(v, CopterVehicle)
        result, reason, _ = v.set_copter_mode(int(p2))
        return result, reason

    def set_mode_message(self, v: V.Vehicle, base_mode: int, custom_mode: int) -> None:
        if base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            assert isinstance(v, CopterVehicle)
            v.set_copter_mode(int(custom_mode))

    def handle_takeoff(self, v: V.Vehicle, command_int_frame: int | None, p7: float,
                       home_amsl: float) -> tuple[int, str]:
        """NAV_TAKEOFF: COMMAND_LONG param7 / COMMAND_INT z in a relative-altitude frame
        (3, 6) = m above home; COMMAND_INT in another frame: DENIED."""
        if command_int_frame is not None and command_int_frame not in (3, 6):
            return V.DENIED, ""
        return v.takeoff(p7 if math.isfinite(p7) else None)

    def gps_ok(self, v: V.Vehicle) -> bool:
        """No fix (and pre-arm checks failing) until the EKF has GPS."""
        return bool(getattr(v, "ekf_ready", True))

    def summary_extra(self, v: V.Vehicle) -> dict[str, Any]:
        assert isinstance(v, CopterVehicle)
        return {
            "autopilot": self.name,
            "ardupilot": {
                "prearm_s": v.prearm_s,
                "ekf_ready_t": v.ekf_ready_t,
                "takeoffs": v.takeoffs,
                "guided_timeouts": list(v.guided_timeouts),
                "guided_stops": dict(v.guided_stops),
                "setpoints_ignored_not_guided": v.ignored_not_guided,
                "land_complete": v.land_complete,
                "disarms": list(v.disarm_reasons),
                "guid_timeout_s": v._guid_timeout(),
            },
        }
