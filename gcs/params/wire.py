"""Parameter values on the wire: MAV_PARAM_TYPE and the two encodings of integers.

PARAM_VALUE / PARAM_SET carry every value in one float32 field. How an integer parameter
travels in it depends on the autopilot:

- PX4 (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``): the int32's four bytes copied
  into the float (``memcpy``, src/modules/mavlink/mavlink_parameters.cpp), so 10016 arrives
  as the denormal 1.4e-41. PX4 applies a PARAM_SET only when its ``param_type`` matches the
  parameter's own (INT32 or REAL32) and otherwise ignores it (no PARAM_VALUE).
- ArduPilot (``..._PARAM_ENCODE_C_CAST``): the value cast to float (``cast_to_float``,
  libraries/GCS_MAVLink/GCS_Param.cpp); a PARAM_SET's type is ignored, the value is converted
  to the parameter's own type.

pymavlink's ``param_set_send`` and MAVProxy's ``param set`` send C-cast floats; MAVProxy knows
nothing of PX4's bytewise ints, QGroundControl and MAVSDK do.
"""

from __future__ import annotations

import enum
import math
import struct

import numpy as np


class ParamType(enum.IntEnum):
    """MAV_PARAM_TYPE."""

    UINT8 = 1
    INT8 = 2
    UINT16 = 3
    INT16 = 4
    UINT32 = 5
    INT32 = 6
    UINT64 = 7
    INT64 = 8
    REAL32 = 9
    REAL64 = 10

    @property
    def is_int(self) -> bool:
        return self not in (ParamType.REAL32, ParamType.REAL64)

    @property
    def int_range(self) -> tuple[int, int]:
        """(lowest, highest) value of an integer type."""
        bits = {1: 8, 2: 8, 3: 16, 4: 16, 5: 32, 6: 32, 7: 64, 8: 64}[int(self)]
        if self.name.startswith("U"):
            return 0, (1 << bits) - 1
        return -(1 << (bits - 1)), (1 << (bits - 1)) - 1


class Encoding(enum.Enum):
    """How integer parameters travel in PARAM_VALUE.param_value."""

    BYTEWISE = "bytewise"  # PX4
    C_CAST = "c_cast"  # ArduPilot (and pymavlink / MAVProxy)


#: HEARTBEAT.autopilot (MAV_AUTOPILOT) values.
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12


def encoding_for(autopilot: int | None) -> Encoding:
    """The integer encoding of a vehicle from its HEARTBEAT.autopilot: C cast for ArduPilot,
    bytewise for PX4 and anything else (the MAVLink parameter protocol's default)."""
    return Encoding.C_CAST if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA else Encoding.BYTEWISE


def decode(wire_value: float, ptype: ParamType, enc: Encoding) -> float | int:
    """The parameter's value from a PARAM_VALUE (int for integer types, else float)."""
    if not ptype.is_int:
        return float(wire_value)
    if enc is Encoding.C_CAST:
        return int(round(wire_value)) if math.isfinite(wire_value) else 0
    raw = struct.pack("<f", wire_value)
    signed = ptype in (ParamType.INT8, ParamType.INT16, ParamType.INT32, ParamType.INT64)
    value = struct.unpack("<i" if signed else "<I", raw)[0]
    if ptype in (ParamType.UINT8, ParamType.INT8, ParamType.UINT16, ParamType.INT16):
        bits = 8 if ptype in (ParamType.UINT8, ParamType.INT8) else 16
        value &= (1 << bits) - 1
        if signed and value >= 1 << (bits - 1):
            value -= 1 << bits
    return int(value)


def encode(value: float | int, ptype: ParamType, enc: Encoding) -> float:
    """PARAM_SET.param_value for ``value`` of type ``ptype``. ValueError for a non-integral
    value of an integer type or one outside the type's range."""
    if not ptype.is_int:
        return float(value)
    if not (math.isfinite(float(value)) and float(value) == int(value)):
        raise ValueError(f"{value!r} is not an integer ({ptype.name})")
    lo, hi = ptype.int_range
    if not lo <= int(value) <= hi:
        raise ValueError(f"{int(value)} outside {ptype.name} [{lo}, {hi}]")
    if enc is Encoding.C_CAST:
        return float(int(value))
    fmt = "<I" if ptype.name.startswith("U") else "<i"
    return float(struct.unpack("<f", struct.pack(fmt, int(value)))[0])


def same_value(a: float | int, b: float | int, ptype: ParamType) -> bool:
    """Equal as the vehicle stores them: integers exactly, REAL32 after rounding to float32."""
    if ptype.is_int:
        return int(a) == int(b)
    fa = struct.unpack("<f", struct.pack("<f", float(a)))[0]
    fb = struct.unpack("<f", struct.pack("<f", float(b)))[0]
    return fa == fb or (math.isnan(fa) and math.isnan(fb))


def format_value(value: float | int, ptype: ParamType) -> str:
    """Text of a value: an integer as is; a REAL32 as the shortest decimal that reads back to
    the same float32 (``0.15``, not ``0.150000005960464478``)."""
    if ptype.is_int:
        return str(int(value))
    f32 = np.float32(value)
    if not np.isfinite(f32):
        return repr(float(f32))
    return str(np.format_float_positional(f32, unique=True, trim="-"))
