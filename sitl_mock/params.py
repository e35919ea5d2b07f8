"""The mock's parameter table (PX4 names where PX4 has the parameter, ``MOCK_*`` otherwise).

Values are stored as Python floats/ints. On the wire (PARAM_VALUE / PARAM_SET) REAL32 params
are plain floats and INT32 params are encoded *bytewise* in the float field, as PX4 does
(``struct.unpack('<f', struct.pack('<i', v))``); :func:`encode_wire` / :func:`decode_wire`
do that conversion.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

#: MAV_PARAM_TYPE values used here.
PARAM_TYPE_INT32 = 6
PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class ParamDef:
    """One parameter: name (<= 16 chars), default, kind ('f' REAL32 or 'i' INT32), range, doc."""

    name: str
    default: float
    kind: str
    minimum: float
    maximum: float
    doc: str


#: The parameter table, in PARAM_REQUEST_LIST index order.
PARAM_DEFS: tuple[ParamDef, ...] = (
    # --- the plant / nominal model (paper axes FLU + yaw rate) --------------------------
    ParamDef("MOCK_TAU_X", 0.5, "f", 0.01, 10.0, "velocity-loop time constant, forward (s)"),
    ParamDef("MOCK_TAU_Y", 0.5, "f", 0.01, 10.0, "velocity-loop time constant, left (s)"),
    ParamDef("MOCK_TAU_Z", 1 / 3, "f", 0.01, 10.0, "velocity-loop time constant, up (s)"),
    ParamDef("MOCK_TAU_YAW", 0.2, "f", 0.01, 10.0, "yaw-rate loop time constant (s)"),
    ParamDef("MOCK_GAIN_X", 1.0, "f", 0.05, 10.0, "steady-state gain, forward (-)"),
    ParamDef("MOCK_GAIN_Y", 1.0, "f", 0.05, 10.0, "steady-state gain, left (-)"),
    ParamDef("MOCK_GAIN_Z", 1.0, "f", 0.05, 10.0, "steady-state gain, up (-)"),
    ParamDef("MOCK_GAIN_YAW", 1.0, "f", 0.05, 10.0, "steady-state gain, yaw rate (-)"),
    ParamDef("MOCK_UMAX_X", 1.0, "f", 0.01, 50.0, "u_max monitor, forward (m/s)"),
    ParamDef("MOCK_UMAX_Y", 1.0, "f", 0.01, 50.0, "u_max monitor, left (m/s)"),
    ParamDef("MOCK_UMAX_Z", 1.0, "f", 0.01, 50.0, "u_max monitor, up (m/s)"),
    ParamDef("MOCK_UMAX_YAW", 1.0, "f", 0.01, 20.0, "u_max monitor, yaw rate (rad/s)"),
    ParamDef("MOCK_MISMATCH", 0.0, "f", -0.9, 10.0, "true plant S,F = nominal * (1 + this)"),
    ParamDef("MOCK_ACK_QUIRK", 1, "i", 0, 1,
             "1: a refused OFFBOARD switch is ACKed ACCEPTED (PX4 quirk); 0: DENIED"),
    # --- multicopter position control limits and auto-mode speeds ------------------------
    ParamDef("MPC_XY_VEL_MAX", 12.0, "f", 0.1, 30.0, "max horizontal speed in auto modes (m/s)"),
    ParamDef("MPC_XY_CRUISE", 5.0, "f", 0.1, 30.0, "horizontal cruise speed (RTL) (m/s)"),
    ParamDef("MPC_Z_VEL_MAX_UP", 3.0, "f", 0.1, 10.0, "max climb rate in auto modes (m/s)"),
    ParamDef("MPC_Z_VEL_MAX_DN", 1.5, "f", 0.1, 10.0, "max descent rate in auto modes (m/s)"),
    ParamDef("MPC_XY_P", 0.95, "f", 0.0, 5.0, "hold/auto horizontal position gain (1/s)"),
    ParamDef("MPC_Z_P", 1.0, "f", 0.0, 5.0, "hold/auto vertical position gain (1/s)"),
    ParamDef("MPC_TKO_SPEED", 1.5, "f", 0.1, 5.0, "take-off climb speed (m/s)"),
    ParamDef("MPC_TKO_RAMP_T", 3.0, "f", 0.0, 10.0,
             "take-off ramp: climb command ramps up over this on lift-off (s); 0 off"),
    ParamDef("MPC_LAND_SPEED", 0.7, "f", 0.1, 5.0, "landing descent speed (m/s)"),
    # 60 in PX4 main (multicopter_autonomous_params.c; read from PX4 SIH a70a558), was 45
    ParamDef("MPC_YAWRAUTO_MAX", 60.0, "f", 1.0, 360.0, "max yaw rate in auto modes (deg/s)"),
    ParamDef("MIS_TAKEOFF_ALT", 2.5, "f", 0.1, 100.0, "take-off altitude above home (m)"),
    ParamDef("RTL_RETURN_ALT", 30.0, "f", 0.0, 500.0, "RTL climb altitude above home (m)"),
    # --- failsafes ------------------------------------------------------------------------
    ParamDef("COM_OF_LOSS_T", 1.0, "f", 0.0, 60.0, "offboard setpoint loss timeout (s)"),
    ParamDef("COM_OBL_RC_ACT", 0, "i", 0, 7,
             "offboard-loss action: 0 Position(=Hold w/o RC),1 Alt,2 Manual,3 RTL,4 Land,"
             "5 Hold,6 Terminate,7 Disarm"),
    ParamDef("FS_HOLD_LAND_T", 5.0, "f", -1.0, 600.0,
             "after a failsafe Hold, switch to Land after this (s); < 0 never"),
    ParamDef("COM_DISARM_LAND", 2.0, "f", -1.0, 20.0, "auto-disarm after landing (s); <= 0 off"),
    ParamDef("COM_DISARM_PRFLT", 10.0, "f", -1.0, 60.0,
             "auto-disarm if no take-off after arming (s); <= 0 off"),
    ParamDef("NAV_DLL_ACT", 0, "i", 0, 6,
             "GCS link-loss action: 0 off, 1 Hold, 2 RTL, 3 Land, 5 Terminate, 6 Disarm"),
    ParamDef("COM_DL_LOSS_T", 10, "i", 1, 300, "GCS heartbeat loss timeout (s)"),
    # geofence_params.c's defaults: served, not enforced (the mock has no fence of its own)
    ParamDef("GF_ACTION", 2, "i", 0, 5,
             "geofence action: 0 none, 1 warning, 2 Hold, 3 Return, 4 Terminate, 5 Land"),
    ParamDef("GF_MAX_HOR_DIST", 0.0, "f", 0.0, 10000.0,
             "max horizontal distance from home (m); 0 off"),
    ParamDef("GF_MAX_VER_DIST", 0.0, "f", 0.0, 10000.0, "max height above home (m); 0 off"),
    ParamDef("COM_RC_LOSS_T", 0.5, "f", 0.0, 35.0, "RC loss timeout (s)"),
    ParamDef("NAV_RCL_ACT", 2, "i", 1, 6,
             "RC loss action: 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm"),
    ParamDef("COM_RCL_EXCEPT", 0, "i", 0, 31,
             "modes ignoring RC loss (bits): 0 Mission, 1 Auto, 2 Offboard, 3 External, 4 Alt "
             "cruise"),
    # --- identity -------------------------------------------------------------------------
    ParamDef("MAV_SYS_ID", 1, "i", 1, 250, "MAVLink system id (read at start-up)"),
    ParamDef("MAV_TYPE", 2, "i", 0, 50, "MAV_TYPE reported (2 = quadrotor)"),
    ParamDef("SYS_HITL", 0, "i", 0, 2, "HITL mode (always 0 here)"),
    ParamDef("SYS_AUTOSTART", 10016, "i", 0, 9999999, "airframe (informational)"),
)


class ParamError(ValueError):
    """A PARAM_SET named an unknown parameter or gave a value out of range."""


class ParamTypeMismatch(ParamError):
    """A PARAM_SET whose MAV_PARAM_TYPE is not the parameter's: PX4 ignores it (no
    PARAM_VALUE, "param types mismatch" on its console; mavlink_parameters.cpp)."""


class ParamStore:
    """Current parameter values with range checks; ``on_change(name, value)`` hooks."""

    def __init__(self, defs: tuple[ParamDef, ...] = PARAM_DEFS) -> None:
        self.defs: tuple[ParamDef, ...] = defs
        self._index: dict[str, int] = {d.name: i for i, d in enumerate(defs)}
        self._values: dict[str, float] = {
            d.name: (int(d.default) if d.kind == "i" else float(d.default)) for d in defs
        }
        self.listeners: list[Callable[[str, float], None]] = []

    def __len__(self) -> int:
        return len(self.defs)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def get(self, name: str) -> float:
        """Value of ``name`` (float or int)."""
        return self._values[name]

    def index_of(self, name: str) -> int:
        return self._index[name]

    def definition(self, name_or_index: str | int) -> ParamDef:
        """Definition by name or by 0-based index; raises ParamError."""
        if isinstance(name_or_index, int):
            if not 0 <= name_or_index < len(self.defs):
                raise ParamError(f"parameter index {name_or_index} out of range 0..{len(self) - 1}")
            return self.defs[name_or_index]
        if name_or_index not in self._index:
            raise ParamError(f"unknown parameter {name_or_index!r}")
        return self.defs[self._index[name_or_index]]

    def set(self, name: str, value: float) -> float:
        """Set ``name`` (range-checked, ints rounded); returns the stored value."""
        d = self.definition(name)
        if not math.isfinite(value):
            raise ParamError(f"{name}: value must be finite, got {value}")
        if not d.minimum <= value <= d.maximum:
            raise ParamError(f"{name}: {value:g} out of range [{d.minimum:g}, {d.maximum:g}]")
        stored: float = int(round(value)) if d.kind == "i" else float(value)
        self._values[name] = stored
        for cb in self.listeners:
            cb(name, stored)
        return stored


def encode_wire(d: ParamDef, value: float) -> tuple[float, int]:
    """(param_value float as sent, MAV_PARAM_TYPE) for PARAM_VALUE; INT32 bytewise like PX4."""
    if d.kind == "i":
        return struct.unpack("<f", struct.pack("<i", int(value)))[0], PARAM_TYPE_INT32
    return float(value), PARAM_TYPE_REAL32


def decode_wire(d: ParamDef, wire_value: float, wire_type: int) -> float:
    """Value from a PARAM_SET, as PX4 takes it: an INT32 parameter only from an INT32 set
    (decoded bytewise), a REAL32 one only from a REAL32 set; any other pairing raises
    :class:`ParamTypeMismatch` (PX4 ignores such a set)."""
    if d.kind == "i" and wire_type == PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire_value))[0])
    if d.kind == "f" and wire_type == PARAM_TYPE_REAL32:
        return float(wire_value)
    raise ParamTypeMismatch(
        f"{d.name}: param types mismatch (set as MAV_PARAM_TYPE {wire_type}, the parameter is "
        f"{'INT32' if d.kind == 'i' else 'REAL32'})")
