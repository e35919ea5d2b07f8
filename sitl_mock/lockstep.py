"""Lockstep on the vehicle's side: the world advances only as far as the station allows.

Wire (MAVLink 2 ``NAMED_VALUE_INT``, common dialect; the whole design is in docs/lockstep.md):

* station -> vehicle, ``name = "LOCKSTEP"``: *grant* number ``time_boot_ms`` (a sequence
  number chosen by the station), ``value`` = vehicle time X (ms): integrate the world in
  physics steps up to the first step at or after X, emitting every message due on the way,
  then halt. ``name = "LOCKSTEP_P"``: the same, but halt right after the first
  ``LOCAL_POSITION_NED`` stamped at or after X has been sent to the granting link (at most
  :data:`STATE_GRANT_BOUND_S` past X when that stream is off). A grant at or before the
  current time advances nothing: it is a barrier ("everything I sent before this is done").
* vehicle -> station, ``name = "LOCKSTEP"``: the *reply*, ``time_boot_ms`` = the vehicle time
  where the world halted (ms), ``value`` = the number of the grant it answers; sent after every
  message that the grant caused. Before the first grant the same message with ``value = -1``
  is the *advertisement*: sent with a HEARTBEAT every :data:`ADVERT_PERIOD_WALL_S` on each link
  no GCS has spoken on yet, and in answer to any GCS HEARTBEAT. (A station tlogs a lockstep
  flight from its first grant: these wall-timed frames are not part of the flight.)

The first link that grants is the lockstep master; grants from other links are counted and
ignored. A grant is neither lost nor delayed by ``--loss`` / ``--latency-ms`` (they apply to
the vehicle's traffic, not to the simulation's clock channel).

Faults: a station that stops granting freezes the world; after :data:`HALT_NOTICE_WALL_S`
of wall time the mock says so once (STATUSTEXT and stderr) and keeps holding. A station whose
UDP port has closed (it exited; seen by ``IP_RECVERR`` on the master link, probed every
:data:`PROBE_WALL_S` while halted) ends lockstep: the mock says so and free-runs on the wall
clock, so its offboard-loss failsafe fires in vehicle time, as PX4's does.
"""

from __future__ import annotations

import contextlib
import socket
from dataclasses import dataclass
from typing import Any

#: names of the grants (station -> vehicle) and of the reply (vehicle -> station)
GRANT_NAME = "LOCKSTEP"
STATE_GRANT_NAME = "LOCKSTEP_P"
REPLY_NAME = GRANT_NAME
#: the advertisement's value (a reply to no grant)
ADVERT_VALUE = -1
#: before the first grant: wall seconds between advertisements on a link no GCS spoke on yet
ADVERT_PERIOD_WALL_S = 0.25
#: a "halt after the next state" grant halts at most this far past its time (vehicle s)
STATE_GRANT_BOUND_S = 1.0
#: wall seconds without a grant before the halted mock says so (once per halt)
HALT_NOTICE_WALL_S = 5.0
#: wall seconds between the halted mock's probes of the station's port (empty datagrams)
PROBE_WALL_S = 1.0
#: Unix time (s) at vehicle time 0 in lockstep (SYSTEM_TIME, the log): 2026-01-01T00:00:00Z,
#: fixed so that two lockstep flights send the same payloads
LOCKSTEP_EPOCH_S = 1767225600.0
#: every STATUSTEXT the lockstep mock sends on the wall clock (the halt notice, the station
#: gone) starts with this: a station never counts such a frame as caused by a grant
NOTICE_PREFIX = "Lockstep: "
#: the seed of a lockstep mock started without --seed (a flight is a function of the seed)
DEFAULT_LOCKSTEP_SEED = 0

_IP_RECVERR = getattr(socket, "IP_RECVERR", 11)
_NAMED_VALUE_INT_ID = (252).to_bytes(3, "little")


def grant_name(m: Any) -> str | None:
    """The grant kind of a NAMED_VALUE_INT (``GRANT_NAME``/``STATE_GRANT_NAME``), else None."""
    name = m.name
    if isinstance(name, bytes):
        name = name.decode("ascii", "replace")
    name = str(name).rstrip("\x00")
    return name if name in (GRANT_NAME, STATE_GRANT_NAME) else None


def split_clock_frames(data: bytes) -> tuple[bytes, bytes]:
    """(the vehicle's frames, the clock's frames) of one datagram: NAMED_VALUE_INT frames (grant
    candidates) pass the fault injection untouched, everything else is the vehicle's traffic.
    A station in lockstep sends a period's frames and its grant in one datagram, the grant
    last. Walks the MAVLink frame headers (no parse); anything it cannot walk is traffic."""
    rest, clock = bytearray(), bytearray()
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic == 0xFD and i + 10 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
            is_clock = data[i + 7:i + 10] == _NAMED_VALUE_INT_ID
        elif magic == 0xFE and i + 6 <= n:
            size, is_clock = 8 + data[i + 1], data[i + 5] == 252
        else:  # not a frame boundary: the rest is the vehicle's (its parser judges it)
            rest.extend(data[i:])
            break
        frame = data[i:i + size]
        (clock if is_clock else rest).extend(frame)
        i += size
    return bytes(rest), bytes(clock)


def watch_port(sock: socket.socket) -> None:
    """Report ICMP port-unreachable on ``sock`` as ``ConnectionRefusedError`` from recv
    (Linux ``IP_RECVERR``; a no-op where the option does not exist)."""
    with contextlib.suppress(OSError):
        sock.setsockopt(socket.IPPROTO_IP, _IP_RECVERR, 1)


@dataclass
class Grant:
    """One grant to carry out: its number, its time (vehicle s) and whether it halts on the
    next state message."""

    seq: int
    until_s: float
    on_state: bool
