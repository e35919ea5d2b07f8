"""Cut a real onboard log down to a small fixture (tests/fixtures/sitl, docs/sitl.md): the
messages kept are byte-identical to the vehicle's, in their original order; only whole
messages are dropped (other topics, other message types, or all but every k-th sample of a
topic), as the autopilot's own logger does when it logs a topic at a lower rate.

- ULog (``.ulg``, PX4): the header, the flag bits, every INFO, INFO_MULTIPLE, PARAMETER and
  PARAMETER_DEFAULT message and the FORMATs the kept topics need; in the data section the
  ADD_LOGGED_MSG and DATA of the kept topics (multi instance 0 only), every logged string,
  SYNC, DROPOUT and parameter change. A ULog with appended data (incompat flag bit 0) is
  refused: dropping messages would move its offsets.
- DataFlash (``.bin``, ArduPilot): every FMT, FMTU, UNIT, MULT and the kept message types,
  optionally only EKF core 0 (the byte after ``TimeUS`` is the core ``C``).
- A tlog (anything else): the kept MAVLink message types, each frame with its timestamp.

``python tests/sitl/trim_onboard_log.py IN OUT TOPIC[:EVERY] ...`` (EVERY 1 keeps each
sample). Nothing here reads a vehicle or builds an autopilot.
"""

from __future__ import annotations

import argparse
import struct
import sys
from pathlib import Path

ULOG_MAGIC = b"ULog\x01\x12\x35"
DF_HEAD = b"\xa3\x95"
DF_FMT = 128
#: DataFlash types kept in every trimmed log (their definitions and units)
DF_ALWAYS = ("FMT", "FMTU", "UNIT", "MULT")


def _format_deps(formats: dict[str, str], roots: list[str]) -> set[str]:
    """The names of the FORMATs ``roots`` need, nested types included."""
    need: set[str] = set()
    todo = list(roots)
    while todo:
        name = todo.pop()
        if name in need or name not in formats:
            continue
        need.add(name)
        for field in formats[name].split(";"):
            if field:
                typ = field.split(" ")[0].split("[")[0]
                if typ in formats:
                    todo.append(typ)
    return need


def trim_ulog(data: bytes, keep: dict[str, int]) -> bytes:
    """``data`` with only the topics of ``keep`` (name -> keep every k-th sample)."""
    if not data.startswith(ULOG_MAGIC):
        raise ValueError("not a ULog")
    msgs: list[tuple[int, bytes]] = []  # (type, whole message)
    pos = 16
    while pos + 3 <= len(data):
        size, mtype = struct.unpack_from("<HB", data, pos)
        end = pos + 3 + size
        if end > len(data):
            break
        msgs.append((mtype, data[pos:end]))
        pos = end
    formats: dict[str, str] = {}
    for mtype, m in msgs:
        if mtype == ord("B") and m[3 + 8] & 1:
            raise ValueError("a ULog with appended data: its offsets would move")
        if mtype == ord("F"):
            name, _, fields = m[3:].decode("latin-1").partition(":")
            formats[name] = fields
    need = _format_deps(formats, list(keep))
    ids: dict[int, int] = {}  # msg_id -> every
    count: dict[int, int] = {}
    out = bytearray(data[:16])
    for mtype, m in msgs:
        c = chr(mtype)
        if c == "F":
            if m[3:].decode("latin-1").partition(":")[0] not in need:
                continue
        elif c == "A":
            multi, msg_id = struct.unpack_from("<BH", m, 3)
            name = m[6:].decode("latin-1")
            if name not in keep or multi != 0:
                continue
            ids[msg_id] = keep[name]
        elif c == "R":
            if struct.unpack_from("<H", m, 3)[0] not in ids:
                continue
        elif c == "D":
            (msg_id,) = struct.unpack_from("<H", m, 3)
            if msg_id not in ids:
                continue
            n = count.get(msg_id, 0)
            count[msg_id] = n + 1
            if n % ids[msg_id]:
                continue
        elif c not in "BIMPQLCSO":
            continue
        out += m
    return bytes(out)


def trim_dataflash(data: bytes, keep: dict[str, int], core0: tuple[str, ...] = ()) -> bytes:
    """``data`` with only the message types of ``keep`` (name -> keep every k-th), and of
    the types in ``core0`` only EKF core 0."""
    if not data.startswith(DF_HEAD):
        raise ValueError("not a DataFlash log")
    lengths: dict[int, int] = {DF_FMT: 89}
    names: dict[int, str] = {DF_FMT: "FMT"}
    count: dict[int, int] = {}
    out = bytearray()
    pos = 0
    while pos + 3 <= len(data):
        if data[pos:pos + 2] != DF_HEAD:
            pos += 1  # resynchronise as DFReader does
            continue
        mtype = data[pos + 2]
        if mtype not in lengths:
            pos += 1
            continue
        end = pos + lengths[mtype]
        if end > len(data):
            break
        m = data[pos:end]
        if mtype == DF_FMT:
            t, length = m[3], m[4]
            lengths[t] = length
            names[t] = m[5:9].rstrip(b"\x00").decode("latin-1")
        name = names[mtype]
        keep_it = name in DF_ALWAYS
        if name in keep and not (name in core0 and m[3 + 8] != 0):
            n = count.get(mtype, 0)
            count[mtype] = n + 1
            keep_it = n % keep[name] == 0
        if keep_it:
            out += m
        pos = end
    return bytes(out)


def trim_tlog(path: Path, keep: dict[str, int]) -> bytes:
    """The tlog at ``path`` with only the message types of ``keep`` (every k-th of each):
    each kept frame byte-identical, after its 8-byte big-endian microsecond timestamp."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
    out = bytearray()
    count: dict[str, int] = {}
    try:
        while (m := conn.recv_match()) is not None:
            name = m.get_type()
            if name not in keep:
                continue
            n = count.get(name, 0)
            count[name] = n + 1
            if n % keep[name] == 0:
                out += struct.pack(">Q", round(m._timestamp * 1e6)) + m.get_msgbuf()
    finally:
        conn.close()
    return bytes(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path)
    ap.add_argument("dst", type=Path)
    ap.add_argument("keep", nargs="+", help="TOPIC[:EVERY]")
    ap.add_argument("--core0", default="", help="DataFlash: comma-separated types kept for "
                    "EKF core 0 only (e.g. XKF1)")
    a = ap.parse_args(argv)
    keep = {k.partition(":")[0]: int(k.partition(":")[2] or 1) for k in a.keep}
    data = a.src.read_bytes()
    if data.startswith(ULOG_MAGIC):
        out = trim_ulog(data, keep)
    elif data.startswith(DF_HEAD):
        out = trim_dataflash(data, keep, tuple(x for x in a.core0.split(",") if x))
    else:
        out = trim_tlog(a.src, keep)
    a.dst.write_bytes(out)
    print(f"{a.src} ({len(data)} B) -> {a.dst} ({len(out)} B)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
