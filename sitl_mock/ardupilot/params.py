"""ArduCopter's parameters: the table (the mock's plant parameters, then ArduPilot's names and
units, cm and cm/s, and the SRn_* stream rates), their wire types (sent C-cast as floats, not
bytewise) and the mission's values as start-up parameters.
"""

from __future__ import annotations

import numpy as np

from mavcommon import ardupilot as ap

from ..params import PARAM_DEFS, ParamDef
from .streams import SR_DEFAULTS, SR_LINKS, STREAM_GROUPS

#: MAV_PARAM_TYPE ArduPilot reports for the mock's integer parameters.
PARAM_TYPE_INT16 = 4
PARAM_TYPE_INT8, PARAM_TYPE_INT32 = 2, 6
#: the MAV_PARAM_TYPE ArduCopter sends each integer parameter with (AP_Int8/16/32; as
#: ArduCopter SITL 90700977 sent them, tests/fixtures/sitl/arducopter_sitl.params); others INT16
AP_INT_TYPES = {"FRAME_CLASS": PARAM_TYPE_INT8, "DISARM_DELAY": PARAM_TYPE_INT8,
                "FS_GCS_ENABLE": PARAM_TYPE_INT8, "FENCE_ENABLE": PARAM_TYPE_INT8,
                "FENCE_TYPE": PARAM_TYPE_INT8, "FENCE_ACTION": PARAM_TYPE_INT8,
                "RTL_ALT": PARAM_TYPE_INT32}
PARAM_TYPE_REAL32 = 9


def _sr_defs() -> tuple[ParamDef, ...]:
    return tuple(
        ParamDef(f"SR{n}_{group}", float(SR_DEFAULTS[group]), "i", 0, 50,
                 f"link {n}: {group} stream group rate (Hz)")
        for n in range(SR_LINKS) for group in STREAM_GROUPS
    )


#: The ArduCopter parameter table: the mock's plant params, then ArduPilot names and units.
PARAM_DEFS_ARDUPILOT: tuple[ParamDef, ...] = tuple(
    d for d in PARAM_DEFS if d.name.startswith("MOCK_") and d.name != "MOCK_ACK_QUIRK"
) + (
    ParamDef("SYSID_THISMAV", 1, "i", 1, 255, "MAVLink system id (read at start-up)"),
    ParamDef("SYSID_MYGCS", 255, "i", 1, 255, "ground station system id (informational)"),
    ParamDef("FRAME_CLASS", 1, "i", 0, 20, "frame class (1 = quad; informational)"),
    ParamDef("GUID_TIMEOUT", ap.GUID_TIMEOUT_DEFAULT, "f", ap.GUID_TIMEOUT_RANGE[0],
             ap.GUID_TIMEOUT_RANGE[1],
             "GUIDED: keep the last velocity this long without setpoints, then zero (s)"),
    ParamDef("DISARM_DELAY", 10, "i", 0, 127,
             "auto-disarm after this long landed, also after arming without take-off (s); 0 off"),
    ParamDef("MOT_SPOOL_TIME", 0.5, "f", 0.05, 2.0, "motor spool up/down time (s)"),
    ParamDef("WPNAV_SPEED", 1000.0, "f", 10.0, 2000.0, "horizontal speed in RTL/auto (cm/s)"),
    ParamDef("WPNAV_SPEED_UP", 250.0, "f", 10.0, 1000.0,
             "climb speed in take-off/RTL/auto (cm/s)"),
    ParamDef("WPNAV_SPEED_DN", 150.0, "f", 10.0, 500.0, "descent speed in RTL/auto (cm/s)"),
    ParamDef("LAND_SPEED", 50.0, "i", 30.0, 200.0, "final landing descent speed (cm/s)"),
    ParamDef("LAND_SPEED_HIGH", 0.0, "i", 0.0, 500.0,
             "landing descent above LAND_ALT_LOW (cm/s); 0: WPNAV_SPEED_DN"),
    ParamDef("LAND_ALT_LOW", 1000.0, "i", 100.0, 10000.0,
             "below this height landing slows to LAND_SPEED (cm)"),
    ParamDef("RTL_ALT", 1500.0, "i", 200.0, 300000.0, "RTL climbs at least to this (cm)"),
    ParamDef("RTL_SPEED", 0.0, "i", 0.0, 2000.0, "RTL horizontal speed (cm/s); 0: WPNAV_SPEED"),
    ParamDef("PSC_POSXY_P", 1.0, "f", 0.0, 5.0, "horizontal position gain (1/s)"),
    ParamDef("PSC_POSZ_P", 1.0, "f", 0.0, 5.0, "vertical position gain (1/s)"),
    ParamDef("ANGLE_MAX", 3000, "i", 1000, 8000, "lean angle limit (cdeg)"),
    ParamDef("ATC_SLEW_YAW", 6000.0, "f", 500.0, 18000.0,
             "yaw rate limit in auto modes (cdeg/s)"),
    ParamDef("FS_GCS_ENABLE", 0, "i", 0, 7,
             "GCS heartbeat loss: 0 off, 1/2/3/4/6 RTL, 5 Land, 7 Brake"),
    ParamDef("FS_GCS_TIMEOUT", 5.0, "f", 2.0, 120.0, "GCS heartbeat loss timeout (s)"),
    # served with AC_Fence's defaults for the preflight's checks; the mock enforces no fence
    ParamDef("FENCE_ENABLE", 0, "i", 0, 1, "fence on (1) or off (0)"),
    ParamDef("FENCE_TYPE", 7, "i", 0, 15, "fences (bits): 0 max altitude, 1 circle, 2 polygon, "
             "3 min altitude"),
    ParamDef("FENCE_ACTION", 1, "i", 0, 5, "on a breach: 0 report, 1 RTL or Land, 2 Land, ..."),
    ParamDef("FENCE_ALT_MAX", 100.0, "f", 10.0, 1000.0, "max altitude fence (m)"),
    ParamDef("FENCE_RADIUS", 300.0, "f", 30.0, 10000.0, "circle fence radius around home (m)"),
    ParamDef("FENCE_MARGIN", 2.0, "f", 1.0, 10.0, "distance kept from the fence (m)"),
) + _sr_defs()


class ParamWire:
    """The parameter half of :class:`sitl_mock.ardupilot.ArduPilotDialect` (a mixin): how
    values go on the wire and what a mission sets at start-up."""

    def startup_params(self, takeoff_alt: float | None, takeoff_speed: float | None,
                       land_speed: float | None) -> dict[str, float]:
        """The mission's climb and landing speeds as WPNAV_SPEED_UP / LAND_SPEED (cm/s,
        clipped to their ranges); the take-off height travels in NAV_TAKEOFF itself."""
        out: dict[str, float] = {}
        if takeoff_speed is not None:
            out["WPNAV_SPEED_UP"] = float(np.clip(takeoff_speed * 100.0, 10.0, 1000.0))
        if land_speed is not None:
            out["LAND_SPEED"] = float(np.clip(land_speed * 100.0, 30.0, 200.0))
        return out

    def encode_param(self, d: ParamDef, value: float) -> tuple[float, int]:
        """ArduPilot sends every value as a float (C cast), with its native type."""
        if d.kind != "i":
            return float(value), PARAM_TYPE_REAL32
        return float(value), AP_INT_TYPES.get(d.name, PARAM_TYPE_INT16)

    def decode_param(self, d: ParamDef, wire_value: float, wire_type: int) -> float:
        return float(round(wire_value)) if d.kind == "i" else float(wire_value)
