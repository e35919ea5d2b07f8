"""COMMAND_LONG results and the matching of COMMAND_ACKs to the calls that wait for them.

Matching rule (:class:`AckBook`): a COMMAND_ACK carries no request id, only the command, and
(MAVLink 2, where the autopilot sets them, as PX4 does) the system/component it answers. So
an ACK is taken by a pending send (a :class:`Claim`) when

- its ``command`` is the claim's command,
- its ``target_system``/``target_component`` are ours, or 0 (not set by the sender),
- it was received after the claim's first send (a stale ACK of an earlier call is never taken),

and a final result (anything but IN_PROGRESS) goes to exactly one claim: the oldest such one
still without a final result (the vehicle answers in the order it received the commands).
IN_PROGRESS ACKs are shown to every such claim (each extends its wait). Nothing clears the
ACKs of another caller. A claim that returns while the vehicle is still working on it, or a
send that does not wait (:meth:`AckBook.claim` with ``hold_s``), stays registered for a while
so that its late final ACK is not taken by a later call of the same command.
"""

from __future__ import annotations

import itertools
import threading
import time
from dataclasses import dataclass, field

from gcs.link.wire import mavlink

ACK_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}


@dataclass(frozen=True)
class CommandResult:
    """Outcome of a COMMAND_LONG: the final ACK result (None: no ACK) and every ACK seen."""

    command: int
    result: int | None
    acks: tuple[int, ...]
    attempts: int

    @property
    def accepted(self) -> bool:
        return self.result == mavlink.MAV_RESULT_ACCEPTED

    @property
    def result_name(self) -> str:
        return (
            "NO_ACK" if self.result is None else ACK_RESULT_NAMES.get(self.result, str(self.result))
        )


@dataclass(frozen=True)
class Ack:
    """One COMMAND_ACK as received (``wall``: monotonic s at reception)."""

    command: int
    result: int
    target_system: int
    target_component: int
    wall: float


@dataclass(eq=False)
class Claim:
    """One pending command: the ACK results delivered to it, in order of arrival."""

    command: int
    sent_wall: float
    seq: int
    results: list[int] = field(default_factory=list)
    final: int | None = None
    #: monotonic s after which the claim is dropped (None: while its caller waits)
    expires_wall: float | None = None


class AckBook:
    """Thread-safe store matching COMMAND_ACKs to claims (rule in the module docstring).
    ``cond`` is notified on every delivery; waiters hold it while reading their claim."""

    def __init__(self, own_system: int, own_component: int) -> None:
        self.own_system = own_system
        self.own_component = own_component
        self.cond = threading.Condition(threading.Lock())
        self._claims: list[Claim] = []
        self._seq = itertools.count()

    def claim(self, command: int, now: float | None = None, hold_s: float | None = None) -> Claim:
        """Register a send of ``command`` made at/after monotonic ``now`` (call it before the
        send). ``hold_s``: nobody waits; the claim absorbs its ACK for that long."""
        t = time.monotonic() if now is None else now
        c = Claim(int(command), t, next(self._seq))
        if hold_s is not None:
            c.expires_wall = t + hold_s
        with self.cond:
            self._prune(t)
            self._claims.append(c)
        return c

    def release(self, claim: Claim, hold_s: float = 0.0, now: float | None = None) -> None:
        """The caller stops waiting; ``hold_s`` > 0 keeps the claim (its final ACK may still
        come, e.g. after IN_PROGRESS) so no later call takes that ACK."""
        t = time.monotonic() if now is None else now
        with self.cond:
            if hold_s > 0 and claim.final is None:
                claim.expires_wall = t + hold_s
            elif claim in self._claims:
                self._claims.remove(claim)

    def deliver(self, ack: Ack) -> Claim | None:
        """File one received ACK; returns the claim that took its final result (None: an
        IN_PROGRESS, or an ACK nobody is owed: for another GCS, stale, unsolicited)."""
        if ack.target_system not in (0, self.own_system) or ack.target_component not in (
            0,
            self.own_component,
        ):
            return None
        with self.cond:
            self._prune(ack.wall)
            owed = [
                c
                for c in self._claims
                if c.command == ack.command and c.final is None and c.sent_wall <= ack.wall
            ]
            taker: Claim | None = None
            if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                for c in owed:
                    c.results.append(ack.result)
            elif owed:
                taker = min(owed, key=lambda c: c.seq)
                taker.results.append(ack.result)
                taker.final = ack.result
                if taker.expires_wall is not None:  # nobody waits for it any more
                    self._claims.remove(taker)
            self.cond.notify_all()
            return taker

    def pending(self) -> int:
        """Number of registered claims (waiting or held)."""
        with self.cond:
            return len(self._claims)

    def _prune(self, now: float) -> None:
        self._claims = [c for c in self._claims if c.expires_wall is None or c.expires_wall >= now]
