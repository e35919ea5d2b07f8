"""What makes the mock PX4 on the wire: identity, mode encoding and the mode-change rules.

The server talks to the autopilot dialect only through :class:`Dialect` (the vehicle class
with its mode/arming/failsafe rules, the parameter table and its wire encoding, HEARTBEAT
fields, mode names, DO_SET_MODE / SET_MODE, stream defaults, AUTOPILOT_VERSION), so a second
dialect (:mod:`sitl_mock.ardupilot`) sits beside this one. PX4's tables come from
:mod:`mavcommon.px4`:
``custom_mode = (main << 16) | (sub << 24)``; mode changes by MAV_CMD_DO_SET_MODE with
param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = main, param3 = sub.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from controller.model import QuadModel
from mavcommon.px4 import MODE_OFFBOARD, px4_custom_mode, px4_mode_name

from . import vehicle as V
from .mission_rules import PX4_RULES, MissionRules
from .params import PARAM_DEFS, ParamDef, ParamStore, decode_wire, encode_wire
from .telemetry import default_rates

if TYPE_CHECKING:
    from .links import Link

#: PX4 v1.15.0 official, packed as PX4 does (major<<24 | minor<<16 | patch<<8 | type).
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255
#: MAV_MODE_FLAG bits PX4 SITL reports in its AUTO modes (custom mode, stabilize, guided,
#: auto) + SAFETY_ARMED.
BASE_MODE = 0x1D
#: PX4 (streams/HEARTBEAT.hpp): custom mode, + stabilize with attitude control, + auto, guided
#: and stabilize in an AUTO mode, + manual input in a manual mode. OFFBOARD: 0x11 (as PX4 SITL
#: a70a5583931d reported it, tests/fixtures/sitl); MANUAL, ALTCTL, POSCTL: 0x51.
BASE_MODE_BY_MAIN = {1: 0x51, 2: 0x51, 3: 0x51, 4: BASE_MODE, 6: 0x11}
ARMED_FLAG = 0x80


#: AUTOPILOT_VERSION.capabilities PX4 reports (INT32 parameters encoded bytewise).
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)


class Dialect(Protocol):
    """The autopilot-specific part of the mock (one implementation per autopilot)."""

    #: ``--autopilot`` name ('px4', 'ardupilot').
    name: str
    #: MAV_AUTOPILOT of the HEARTBEAT.
    autopilot: int
    #: AUTOPILOT_VERSION.flight_sw_version.
    flight_sw_version: int
    #: AUTOPILOT_VERSION.capabilities.
    capabilities: int
    #: ARM_DISARM param2 value that forces arming/disarming.
    force_magic: int
    #: The parameter table (PARAM_REQUEST_LIST order).
    param_defs: tuple[ParamDef, ...]
    #: Whether REQUEST_DATA_STREAM is honoured (else counted as an ignored message).
    data_streams: bool
    #: Parameter holding the MAVLink system id.
    sysid_param: str
    #: How its mission manager runs the mission protocol (sitl_mock.mission_rules).
    mission_rules: MissionRules

    def make_vehicle(self, nominal: QuadModel, params: ParamStore, plant: V.PlantOptions,
                     physics_hz: float) -> V.Vehicle:
        """The vehicle with this autopilot's mode, arming and failsafe rules."""
        ...

    def startup_params(self, takeoff_alt: float | None, takeoff_speed: float | None,
                       land_speed: float | None) -> dict[str, float]:
        """Parameter values for the mission's take-off height (m), climb and landing speeds
        (m/s); None: keep the default."""
        ...

    def handle_takeoff(self, v: V.Vehicle, command_int_frame: int | None, p7: float,
                       home_amsl: float) -> tuple[int, str]:
        """MAV_CMD_NAV_TAKEOFF: ``p7`` is param7 (COMMAND_LONG) or z (COMMAND_INT, frame
        ``command_int_frame``); ``home_amsl`` the home altitude (m AMSL)."""
        ...

    def encode_param(self, d: ParamDef, value: float) -> tuple[float, int]:
        """(PARAM_VALUE.param_value, MAV_PARAM_TYPE) of a value."""
        ...

    def decode_param(self, d: ParamDef, wire_value: float, wire_type: int) -> float:
        """The value a PARAM_SET carries."""
        ...

    def default_rates(self, kind: str) -> dict[int, float]:
        """Stream rates (Hz, simulated) a new 'api' or 'gcs' link starts with."""
        ...

    def setup_links(self, links: list[Link], params: ParamStore) -> None:
        """Adjust the links' stream tables once the parameters are known."""
        ...

    def interval_set(self, link: Link, msg_id: int, interval_us: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL was applied to ``link`` (already in its table)."""
        ...

    def request_data_stream(self, link: Link, stream_id: int, rate_hz: float,
                            start: bool) -> None:
        """REQUEST_DATA_STREAM (legacy stream groups; only called if :attr:`data_streams`)."""
        ...

    def message_available(self, v: V.Vehicle, msg_id: int) -> bool:
        """Whether a scheduled ``msg_id`` is sent now (e.g. no position before the EKF has one)."""
        ...

    def summary_extra(self, v: V.Vehicle) -> dict[str, Any]:
        """Dialect-specific entries merged into summary.json (empty for PX4)."""
        ...

    def gps_ok(self, v: V.Vehicle) -> bool:
        """Whether GPS_RAW_INT reports a 3D fix and SYS_STATUS a healthy GPS and pre-arm."""
        ...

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

    name = "px4"
    autopilot = mavlink.MAV_AUTOPILOT_PX4
    flight_sw_version = FLIGHT_SW_VERSION
    capabilities = CAPABILITIES
    force_magic = V.FORCE_MAGIC
    param_defs = PARAM_DEFS
    data_streams = False
    sysid_param = "MAV_SYS_ID"
    mission_rules = PX4_RULES

    def make_vehicle(self, nominal: QuadModel, params: ParamStore, plant: V.PlantOptions,
                     physics_hz: float) -> V.Vehicle:
        return V.Vehicle(nominal, params, plant, physics_hz=physics_hz)

    def startup_params(self, takeoff_alt: float | None, takeoff_speed: float | None,
                       land_speed: float | None) -> dict[str, float]:
        out = {}
        for name, value in (("MIS_TAKEOFF_ALT", takeoff_alt), ("MPC_TKO_SPEED", takeoff_speed),
                            ("MPC_LAND_SPEED", land_speed)):
            if value is not None:
                out[name] = float(value)
        return out

    def handle_takeoff(self, v: V.Vehicle, command_int_frame: int | None, p7: float,
                       home_amsl: float) -> tuple[int, str]:
        """param7 / z: altitude AMSL (m), like PX4; COMMAND_INT in a *_RELATIVE_ALT frame
        (3, 6) gives it above home. NaN or too low: MIS_TAKEOFF_ALT."""
        rel = None
        relative = command_int_frame is not None and command_int_frame in (3, 6)
        if math.isfinite(p7):
            rel = p7 if relative else p7 - home_amsl
            if rel <= 0.1:
                rel = None
        return v.takeoff(rel)

    def encode_param(self, d: ParamDef, value: float) -> tuple[float, int]:
        return encode_wire(d, value)

    def decode_param(self, d: ParamDef, wire_value: float, wire_type: int) -> float:
        return decode_wire(d, wire_value, wire_type)

    def default_rates(self, kind: str) -> dict[int, float]:
        return default_rates(kind)

    def setup_links(self, links: list[Link], params: ParamStore) -> None:
        return None

    def interval_set(self, link: Link, msg_id: int, interval_us: float) -> None:
        return None

    def request_data_stream(self, link: Link, stream_id: int, rate_hz: float,
                            start: bool) -> None:
        return None  # never called: PX4 ignores REQUEST_DATA_STREAM (data_streams False)

    def message_available(self, v: V.Vehicle, msg_id: int) -> bool:
        return True

    def summary_extra(self, v: V.Vehicle) -> dict[str, Any]:
        return {}

    def gps_ok(self, v: V.Vehicle) -> bool:
        return True

    def heartbeat(self, v: V.Vehicle) -> tuple[int, int, int]:
        main, sub = v.mode
        base = BASE_MODE_BY_MAIN.get(int(main), BASE_MODE) | (ARMED_FLAG if v.armed else 0)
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
