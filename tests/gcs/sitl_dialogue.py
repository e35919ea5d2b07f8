"""What the station relies on from an autopilot, read from a tlog (test helper for the SITL
recordings in tests/fixtures/sitl, docs/sitl.md): the vehicle's HEARTBEAT identity, the modes
it reported in order, its landed states in order, and each command the station sent with the
result the vehicle acknowledged."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

GCS_SYSID = 255


@dataclass
class Dialogue:
    """``identity``: {(type, autopilot, mavlink_version)}; ``base_flags``: the base_mode
    values seen; ``modes``: custom_mode values in order (repeats collapsed); ``landed``:
    landed states in order (repeats collapsed); ``acks``: (command, param1 as int, result) of
    each station command in order; ``armed_modes``: custom_mode at each arming;
    ``base_by_state``: (custom_mode, armed) -> the base_mode values seen in that state."""

    identity: set[tuple[int, int, int]] = field(default_factory=set)
    base_flags: set[int] = field(default_factory=set)
    modes: list[int] = field(default_factory=list)
    landed: list[int] = field(default_factory=list)
    acks: list[tuple[int, int, int]] = field(default_factory=list)
    armed_modes: list[int] = field(default_factory=list)
    base_by_state: dict[tuple[int, bool], set[int]] = field(default_factory=dict)


def read_dialogue(tlog: Path, sysid: int = 1) -> Dialogue:
    """The :class:`Dialogue` of vehicle ``sysid`` (component 1) with the station in ``tlog``."""
    d = Dialogue()
    log = mavutil.mavlink_connection(str(tlog), dialect="common")
    pending: dict[int, int] = {}
    armed = False
    try:
        while True:
            try:
                m = log.recv_match(type=["HEARTBEAT", "EXTENDED_SYS_STATE", "COMMAND_LONG",
                                         "COMMAND_ACK"])
            except Exception:  # a torn last record
                break
            if m is None:
                break
            src, kind = m.get_srcSystem(), m.get_type()
            if src == GCS_SYSID:
                if kind == "COMMAND_LONG":
                    pending[int(m.command)] = int(m.param1)
                continue
            if src != sysid or m.get_srcComponent() != 1:
                continue
            if kind == "HEARTBEAT":
                d.identity.add((int(m.type), int(m.autopilot), int(m.mavlink_version)))
                d.base_flags.add(int(m.base_mode))
                if not d.modes or d.modes[-1] != m.custom_mode:
                    d.modes.append(int(m.custom_mode))
                now = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                d.base_by_state.setdefault((int(m.custom_mode), now), set()).add(int(m.base_mode))
                if now and not armed:
                    d.armed_modes.append(int(m.custom_mode))
                armed = now
            elif kind == "EXTENDED_SYS_STATE":
                if not d.landed or d.landed[-1] != m.landed_state:
                    d.landed.append(int(m.landed_state))
            elif kind == "COMMAND_ACK" and int(m.command) in pending:
                d.acks.append((int(m.command), pending.pop(int(m.command)), int(m.result)))
    finally:
        log.close()
    return d
