"""Writers of the two onboard flight-log formats, byte by byte from their specifications
(no reader library is needed to write them; pyulog and pymavlink's DFReader read them back).

- :class:`ULogWriter`: PX4's ULog (docs.px4.io "ULog File Format"): the 16-byte header (magic
  ``ULog\\x01\\x12\\x35``, version 1, start time in us), the FLAG_BITS message, then
  definitions (INFO 'I', FORMAT 'F', PARAMETER 'P') and the data section (ADD_LOGGED_MSG 'A',
  DATA 'D', LOGGING 'L'). Every message is ``uint16 size, uint8 type, payload``.
- :class:`DataFlashWriter`: ArduPilot's DataFlash ``.bin``: each message ``0xA3 0x95 id
  payload``; the FMT message (id 128) first describes itself, then every other type.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

#: ULog field type -> struct code.
_ULOG_TYPES = {"int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i",
               "uint32_t": "I", "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d",
               "bool": "?", "char": "c"}
ULOG_MAGIC = b"ULog\x01\x12\x35"


def _ulog_struct(fields: Sequence[tuple[str, str]]) -> struct.Struct:
    code = "<"
    for ftype, _name in fields:
        base, _, n = ftype.partition("[")
        count = int(n.rstrip("]")) if n else 1
        code += f"{count}{_ULOG_TYPES[base]}" if count > 1 else _ULOG_TYPES[base]
    return struct.Struct(code)


class ULogWriter:
    """An in-memory ULog: :meth:`topic` definitions first, then :meth:`data` rows.
    Times are us since boot (``uint64_t timestamp``, every topic's first field)."""

    def __init__(self, start_us: int) -> None:
        self.buf = bytearray(ULOG_MAGIC + b"\x01" + struct.pack("<Q", int(start_us)))
        self._msg(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))  # FLAG_BITS: no flags
        self._structs: dict[str, tuple[int, struct.Struct]] = {}
        self._formats: dict[str, list[tuple[str, str]]] = {}
        self._data_started = False

    def _msg(self, kind: bytes, payload: bytes) -> None:
        self.buf += struct.pack("<HB", len(payload), kind[0]) + payload

    def info(self, key: str, value: str) -> None:
        """An INFO message ``char[len] key`` = value (definitions section only)."""
        raw = value.encode()
        k = f"char[{len(raw)}] {key}".encode()
        self._msg(b"I", bytes([len(k)]) + k + raw)

    def param(self, name: str, value: float, is_int: bool) -> None:
        """A PARAMETER message: ``int32_t NAME`` or ``float NAME``."""
        k = f"{'int32_t' if is_int else 'float'} {name}".encode()
        raw = struct.pack("<i", int(value)) if is_int else struct.pack("<f", float(value))
        self._msg(b"P", bytes([len(k)]) + k + raw)

    def topic(self, name: str, fields: Sequence[tuple[str, str]]) -> None:
        """FORMAT of a topic (``fields``: (type, name), the first ``uint64_t timestamp``) and
        its subscription (ADD_LOGGED_MSG, multi id 0); all before the first :meth:`data`."""
        assert not self._data_started, "topics are defined before the data"
        assert fields[0] == ("uint64_t", "timestamp")
        self._formats[name] = list(fields)
        fmt = name + ":" + "".join(f"{t} {n};" for t, n in fields)
        self._msg(b"F", fmt.encode())

    def _subscribe_all(self) -> None:
        for msg_id, (name, fields) in enumerate(self._formats.items()):
            self._structs[name] = (msg_id, _ulog_struct(fields))
            self._msg(b"A", struct.pack("<BH", 0, msg_id) + name.encode())
        self._data_started = True

    def data(self, name: str, values: Sequence[float | int | bool]) -> None:
        """One DATA row of topic ``name`` (values flat, arrays expanded, in field order)."""
        if not self._data_started:
            self._subscribe_all()
        msg_id, st = self._structs[name]
        self._msg(b"D", struct.pack("<H", msg_id) + st.pack(*values))

    def log(self, level: int, t_us: int, text: str) -> None:
        """A LOGGING message (level '0'..'7' as in syslog, 6 = info)."""
        if not self._data_started:
            self._subscribe_all()
        self._msg(b"L", struct.pack("<BQ", 48 + level, int(t_us)) + text.encode())


#: DataFlash format character -> struct code (pymavlink DFReader's table).
_DF_TYPES = {"b": "b", "B": "B", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f", "d": "d",
             "n": "4s", "N": "16s", "Z": "64s", "c": "h", "C": "H", "e": "i", "E": "I",
             "L": "i", "M": "B", "q": "q", "Q": "Q"}
#: formats stored scaled by 100 (centi-units): the writer multiplies, the reader divides
_DF_CENTI = frozenset("cCeE")
DF_HEAD = b"\xa3\x95"
DF_FMT_ID = 128


class DataFlashWriter:
    """An in-memory DataFlash log: :meth:`define` each message type, then :meth:`write`."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self._defs: dict[str, tuple[int, str, struct.Struct]] = {}
        self._fmt = struct.Struct("<BB4s16s64s")
        self._emit_fmt(DF_FMT_ID, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns")
        self._next_id = 1

    def _emit_fmt(self, msg_id: int, name: str, fmt: str, columns: str) -> None:
        st = struct.Struct("<" + "".join(_DF_TYPES[c] for c in fmt))
        self.buf += DF_HEAD + bytes([DF_FMT_ID]) + self._fmt.pack(
            msg_id, 3 + st.size, name.encode(), fmt.encode(), columns.encode())
        self._defs[name] = (msg_id, fmt, st)

    def define(self, name: str, fmt: str, columns: str) -> None:
        """A message type: ``fmt`` DataFlash format characters, ``columns`` comma-separated."""
        assert len(fmt) == len(columns.split(",")), (name, fmt, columns)
        self._emit_fmt(self._next_id, name, fmt, columns)
        self._next_id += 1

    def write(self, name: str, *values: float | int | str) -> None:
        """One message; centi-unit fields (c, C, e, E) given in their units (deg, not cdeg)."""
        msg_id, fmt, st = self._defs[name]
        packed: list[object] = []
        for ch, v in zip(fmt, values, strict=True):
            if ch in "nNZ":
                packed.append(str(v).encode())
            elif ch in _DF_CENTI:
                packed.append(int(round(float(v) * 100)))
            elif ch in "fd":
                packed.append(float(v))
            else:
                packed.append(int(v))
        self.buf += DF_HEAD + bytes([msg_id]) + st.pack(*packed)
