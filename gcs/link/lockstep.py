"""Lockstep on the station's side: this link's grants to a ``sitl-mock --lockstep`` vehicle.

The wire is :mod:`sitl_mock.lockstep`'s (NAMED_VALUE_INT ``LOCKSTEP`` / ``LOCKSTEP_P``
grants, ``LOCKSTEP`` replies; design and faults in docs/lockstep.md). Here:

* :meth:`LockstepClock.advance` sends grant ``n`` for vehicle time X and blocks until reply
  ``n``. The vehicle sends its reply after every frame that the grant caused, and the receive
  thread handles frames in order, so when the reply is in, the telemetry holds exactly the
  world up to the halt: the control thread decides on a state that does not depend on timing.
* :meth:`sync` is a grant that advances nothing: a barrier after this station sent something
  (a command, a parameter) whose answers must be in before the state is looked at.
* The station's HEARTBEAT is sent in vehicle time (1 Hz), before the grant that crosses
  each second, instead of by a wall-clock thread.
* A vehicle that does not reply within ``dead_wall_s`` of wall time is dead: :meth:`advance`
  returns False and the link reports it lost. Until then a silent vehicle is a stalled one
  (its world is frozen too), and the station waits.

Only the control thread grants. Times are vehicle ms (``time_boot_ms``).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

#: the wire's names (the same as sitl_mock.lockstep's; not imported: the station does not
#: depend on the mock)
GRANT_NAME = b"LOCKSTEP"
STATE_GRANT_NAME = b"LOCKSTEP_P"
REPLY_NAME = "LOCKSTEP"
ADVERT_VALUE = -1
#: vehicle ms one grant advances when the waiter names no time of its own
QUANTUM_MS = 20.0
#: wall seconds without a reply before the vehicle counts as dead
DEAD_WALL_S = 30.0
#: the station's HEARTBEAT period in vehicle ms
HEARTBEAT_PERIOD_MS = 1000.0

SendGrant = Callable[[int, bytes, int], bool]


class LockstepClock:
    """Grants for one link. ``send_grant(seq, name, value_ms)`` sends one NAMED_VALUE_INT;
    ``send_heartbeat()`` one station HEARTBEAT. :meth:`on_reply` is called by the receive
    thread for every ``LOCKSTEP`` reply."""

    def __init__(
        self,
        send_grant: SendGrant,
        send_heartbeat: Callable[[], bool],
        *,
        quantum_ms: float = QUANTUM_MS,
        dead_wall_s: float = DEAD_WALL_S,
    ) -> None:
        self._send_grant = send_grant
        self._send_heartbeat = send_heartbeat
        self.quantum_ms = float(quantum_ms)
        self.dead_wall_s = float(dead_wall_s)
        self._cond = threading.Condition()
        self._seq = 0
        self._replied = 0
        #: vehicle time (ms) where the world halted at the last reply
        self.reached_ms = 0.0
        #: wall time (monotonic s) of the last reply: the station's "now" in lockstep
        self.reply_wall = time.monotonic()
        #: something was sent since the last reply (its answers may still be in flight)
        self.dirty = True
        self.grants = 0
        self.dead = False
        self._next_heartbeat_ms = 0.0

    def on_reply(self, seq: int, t_ms: float, now_wall: float) -> None:
        """Receive thread: reply ``seq``, the world halted at ``t_ms``."""
        with self._cond:
            if seq > self._replied:
                self._replied = seq
                self.reached_ms = float(t_ms)
                self.reply_wall = now_wall
                self._cond.notify_all()

    def sent(self) -> None:
        """The link sent a frame (answers to it may follow)."""
        self.dirty = True

    def sync(self) -> bool:
        """A barrier grant (advances nothing); False if the vehicle is dead."""
        return self._grant(GRANT_NAME, self.reached_ms)

    def advance(self, target_ms: float, on_state: bool = False) -> bool:
        """Grant up to ``target_ms`` (``on_state``: until the first LOCAL_POSITION_NED at
        or after it) and wait for the reply; False if the vehicle is dead."""
        if target_ms >= self._next_heartbeat_ms:
            self._send_heartbeat()
            self._next_heartbeat_ms += HEARTBEAT_PERIOD_MS * (
                1 + (target_ms - self._next_heartbeat_ms) // HEARTBEAT_PERIOD_MS
            )
        return self._grant(STATE_GRANT_NAME if on_state else GRANT_NAME, target_ms)

    def _grant(self, name: bytes, target_ms: float) -> bool:
        if self.dead:
            return False
        self._seq += 1
        seq = self._seq
        self.grants += 1
        if not self._send_grant(seq, name, int(round(target_ms))):
            self.dead = True
            return False
        deadline = time.monotonic() + self.dead_wall_s
        with self._cond:
            while self._replied < seq:
                left = deadline - time.monotonic()
                if left <= 0:
                    self.dead = True
                    return False
                self._cond.wait(min(left, 0.5))
        self.dirty = False
        return True
