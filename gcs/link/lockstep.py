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

import math
import threading
import time
from collections.abc import Callable
from typing import Any

#: the wire's names (the same as sitl_mock.lockstep's; not imported: the station does not
#: depend on the mock)
GRANT_NAME = b"LOCKSTEP"
STATE_GRANT_NAME = b"LOCKSTEP_P"
REPLY_NAME = "LOCKSTEP"
ADVERT_VALUE = -1
#: the start of every STATUSTEXT a lockstep mock sends on the wall clock (halt notice, ...)
NOTICE_PREFIX = "Lockstep: "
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
        #: wall time (monotonic s) of the last reply that advanced the world: the station's
        #: "now" in lockstep (a barrier's reply does not make older frames look stale)
        self.reply_wall = time.monotonic()
        #: something was sent since the last reply (its answers may still be in flight)
        self.dirty = True
        self.grants = 0
        self.dead = False
        self._next_heartbeat_ms = 0.0
        #: the fleet this clock advances with (None: on its own)
        self.group: LockstepGroup | None = None

    def on_reply(self, seq: int, t_ms: float, now_wall: float) -> None:
        """Receive thread: reply ``seq``, the world halted at ``t_ms``."""
        with self._cond:
            if seq > self._replied:
                self._replied = seq
                if t_ms > self.reached_ms or seq == 1:  # the world moved (not a barrier)
                    self.reply_wall = now_wall
                self.reached_ms = float(t_ms)
                self._cond.notify_all()

    def awaiting_reply(self) -> bool:
        """A grant after the first was sent whose reply has not arrived yet: what the vehicle
        sends now was caused by the grants (the receive thread reads this before it handles
        each frame, so the reply itself still counts). Until the first grant's reply it is
        False: an advertisement the vehicle sent on the wall clock just before that grant
        reached it arrives in that window, indistinguishable from the world's t = 0 frames,
        so neither is the flight's (the same frames every run; docs/lockstep.md)."""
        return 1 <= self._replied < self._seq

    def caused(self, msg: Any) -> bool:
        """``msg`` (a received frame) belongs to the flight: it arrived while a grant awaits
        its reply (:meth:`awaiting_reply`) and is no wall-timed notice of the vehicle (a
        STATUSTEXT starting :data:`NOTICE_PREFIX`: sent while the world was halted, it can
        sit in the socket until after the station's next grant left)."""
        if not self.awaiting_reply():
            return False
        if msg.get_type() == "STATUSTEXT":
            text = getattr(msg, "text", "")
            if isinstance(text, bytes):
                text = text.decode("utf-8", "replace")
            return not str(text).startswith(NOTICE_PREFIX)
        return True

    def sent(self) -> None:
        """The link sent a frame (answers to it may follow)."""
        self.dirty = True

    def sync(self) -> bool:
        """A barrier grant (advances nothing); False if the vehicle is dead."""
        return self._grant(GRANT_NAME, self.reached_ms)


    def advance(self, target_ms: float, on_state: bool = False) -> bool:
        """Grant up to ``target_ms`` (``on_state``: until the first LOCAL_POSITION_NED at
        or after it) and wait for the reply; False if the vehicle is dead. A clock in a
        :class:`LockstepGroup` advances with the group instead (a time grant)."""
        if self.group is not None:
            return self.group.advance(target_ms)
        return self.wait(self.send(target_ms, on_state))

    def send(self, target_ms: float, on_state: bool = False) -> int:
        """Send one advancing grant (the station's HEARTBEAT first when it crosses a second);
        its number, 0 if the vehicle is dead or the send failed."""
        if target_ms >= self._next_heartbeat_ms:
            self._send_heartbeat()
            self._next_heartbeat_ms += HEARTBEAT_PERIOD_MS * (
                1 + (target_ms - self._next_heartbeat_ms) // HEARTBEAT_PERIOD_MS
            )
        return self._send(STATE_GRANT_NAME if on_state else GRANT_NAME, target_ms)

    def _send(self, name: bytes, target_ms: float) -> int:
        if self.dead:
            return 0
        self._seq += 1
        self.grants += 1
        # whole ms, rounded up: a grant never falls short of the time waited for
        if not self._send_grant(self._seq, name, math.ceil(target_ms - 1e-6)):
            self.dead = True
            return 0
        return self._seq

    def wait(self, seq: int) -> bool:
        """Wait for reply ``seq`` (at most ``dead_wall_s``); False if the vehicle is dead."""
        if seq == 0:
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

    def _grant(self, name: bytes, target_ms: float) -> bool:
        return self.wait(self._send(name, target_ms))


class LockstepGroup:
    """Lockstep clocks whose worlds advance together: a fleet flown from one station.

    The participants are the threads that fly (each session's control thread, while it runs
    a job: :meth:`enter` / :meth:`leave`). The group advances only when every participant
    waits in :meth:`advance`, then to the earliest time any of them asked for, every member's
    world at once (time grants sent to all, then every reply awaited), so all vehicles share
    one clock, *fleet time* = every member's vehicle time. Before it grants, ``on_barrier(t_ms)``
    runs with every participant waiting: what the vehicles share (the horizon board) is
    committed there and the separation is checked, so a step never depends on which thread ran
    first. A member that joins later is first advanced to the group's time."""

    def __init__(self, on_barrier: Callable[[float], None] | None = None) -> None:
        self.on_barrier = on_barrier
        self._cond = threading.Condition()
        self._clocks: list[LockstepClock] = []
        self._active = 0
        self._waiting: list[float] = []
        self._epoch = 0
        self._ok = True
        #: fleet time (vehicle ms) of the last step
        self.reached_ms = 0.0
        self.steps = 0

    @property
    def participants(self) -> int:
        """Threads flying now (in a job, or holding the group)."""
        return self._active

    def now_s(self) -> float:
        """Fleet time (vehicle s)."""
        return self.reached_ms / 1000.0

    def join(self, clock: LockstepClock) -> bool:
        """Add an engaged clock, first advancing its world to the group's time."""
        with self._cond:
            if self.reached_ms > clock.reached_ms and not clock.wait(clock.send(self.reached_ms)):
                return False
            clock.group = self
            self._clocks.append(clock)
            return True

    def enter(self) -> None:
        """A participant starts flying (its waits now hold the group back)."""
        with self._cond:
            self._active += 1
            self._cond.notify_all()

    def leave(self) -> None:
        """A participant stops flying."""
        with self._cond:
            self._active = max(0, self._active - 1)
            self._cond.notify_all()

    def hold_until(self, participants: int, timeout_wall_s: float) -> None:
        """Hold the group (as a participant that never waits) until ``participants`` others
        are flying, then let go: several vehicles that start together start at one fleet time,
        whichever thread the scheduler runs first (at most ``timeout_wall_s``)."""
        deadline = time.monotonic() + timeout_wall_s
        with self._cond:
            self._active += 1
            while self._active < participants + 1 and time.monotonic() < deadline:
                self._cond.wait(0.05)
        self.leave()

    def advance(self, target_ms: float) -> bool:
        """A participant waits for fleet time ``target_ms``: True once the group stepped (to
        that time or an earlier one another participant needed), False if a vehicle is dead."""
        with self._cond:
            epoch = self._epoch
            self._waiting.append(float(target_ms))
            # no wake-up of the others here: the participant whose arrival completes the set
            # steps the group itself (below), and enter/leave wake the waiters when the count
            # of participants changes; waking every waiter on every arrival cost each step
            # N - 1 thread switches for nothing (a fleet's GIL ping-pong, #25)
            while self._epoch == epoch:
                if len(self._waiting) >= max(self._active, 1):
                    self._step(min(self._waiting))
                    break
                self._cond.wait(0.5)
            return self._ok

    def _step(self, target_ms: float) -> None:
        """Under the lock, every participant waiting: barrier, then all worlds to the target."""
        target = max(float(math.ceil(target_ms - 1e-6)), self.reached_ms)
        if self.on_barrier is not None:
            self.on_barrier(self.reached_ms)
        seqs = [(c, c.send(target)) for c in self._clocks]
        ok = all(c.wait(seq) for c, seq in seqs)
        self.reached_ms = max([self.reached_ms] + [c.reached_ms for c in self._clocks])
        self._ok = ok
        self.steps += 1
        self._epoch += 1
        self._waiting.clear()
        self._cond.notify_all()
