"""The lockstep side of :class:`gcs.link.vehicle.VehicleLink` (docs/lockstep.md): engaging
a ``sitl-mock --lockstep`` vehicle, grants (one datagram each, with the frames held since the
last), the wait that advances the vehicle's world until a predicate holds, and the dead-vehicle
rule. A mixin over the link's own state (``_ls``, ``_state``, ``_transport``, ``_cond``, ...),
set up by ``VehicleLink.__init__``; budgets are vehicle ms, bounds on a dead world wall s."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from gcs.link import telemetry
from gcs.link.errors import LinkError, LockstepMismatch
from gcs.link.lockstep import LockstepClock
from gcs.link.telemetry import TelemetryState


class LockstepMixin:
    """Lockstep for :class:`~gcs.link.vehicle.VehicleLink` (see the module docstring)."""

    _ls: LockstepClock | None
    _state: TelemetryState
    _transport: Any
    _cond: Any
    _pos_cond: Any
    _group: Any
    url: str

    @property
    def lockstep(self) -> bool:
        """Lockstep is engaged: the vehicle's world moves only on this link's grants."""
        return self._ls is not None

    @property
    def wall_timed_frames(self) -> int:
        """Frames received in lockstep that no grant caused (the vehicle's wall-timed ones:
        a halt notice, an advertisement): handled, but not part of the flight's tlog."""
        return int(self._transport.ungated_frames) if self._ls is not None else 0

    @property
    def lockstep_grants(self) -> int:
        """Grants sent so far (0 on the wall clock)."""
        return 0 if self._ls is None else self._ls.grants

    def now_wall(self) -> float:
        """This link's "now" for wall-time rules (monotonic s): the wall clock, or in
        lockstep the arrival of the last reply (the world stood still since then, so a
        stalled or busy station never makes the state look old), until the lockstep vehicle
        is found dead: then the wall clock again (its world is gone, not standing still, so
        every wall-time bound on a wait expires instead of waiting on a frozen clock)."""
        if self._ls is None or self._ls.dead:
            return time.monotonic()
        return self._ls.reply_wall

    def engage_lockstep(self, timeout_wall_s: float = 2.0) -> None:
        """Start the vehicle's world on this link's grants (after :meth:`wait_heartbeat`).
        LinkError if the vehicle did not advertise lockstep (nothing was sent to it but
        HEARTBEATs)."""
        if self._ls is not None:
            return
        st = self.wait_for(lambda _s: self.lockstep_advertised, timeout_wall_s)
        if st is None:
            raise LockstepMismatch(
                f"--lockstep: the vehicle on {self.url} does not advertise lockstep (only "
                "sitl-mock --lockstep does; a real autopilot never); nothing was armed"
            )
        tr = self._transport
        tr.stop_heartbeats()
        clock = LockstepClock(self._send_grant, tr.send_heartbeat)
        tr.tlog_gate = clock.caused  # the flight's traffic: what the grants caused
        tr.tlog_enabled = True
        with tr.send_lock:
            tr.hold_frames()
        self._ls = clock
        # the first grant starts the world at t = 0; a fleet's member then catches up with it
        if not clock.advance(0.0) or (self._group is not None and not self._group.join(clock)):
            raise LinkError(f"--lockstep: the vehicle on {self.url} did not answer its first grant")

    def _send_grant(self, seq: int, name: bytes, value_ms: int) -> bool:
        """One grant, and with it (one datagram) every frame held since the last one."""

        def send(mav: Any) -> None:
            mav.named_value_int_send(seq & 0xFFFFFFFF, name, value_ms)
            self._transport.release_frames()

        return self._transport.send(send)

    def _sent(self) -> None:
        if self._ls is not None:
            self._ls.sent()

    def _lockstep_dead(self) -> None:
        """The lockstep vehicle stopped replying: link lost (said once; every later wait on
        the dead clock returns at once)."""
        with self._cond:
            first = not self._state.link_lost
            if first:
                self._state = telemetry.apply(self._state, {"link_lost": True})
            self._cond.notify_all()
            self._pos_cond.notify_all()
        if not first:
            return
        self._emit(
            "link_lost",
            f"lockstep: no reply from the vehicle for {self._ls.dead_wall_s if self._ls else 0:.0f}"
            " s (wall): it is gone",
        )

    def _ls_wait(
        self,
        pred: Callable[[TelemetryState], bool],
        budget_ms: float,
        *,
        hint_ms: float | None = None,
        sync: bool = True,
    ) -> TelemetryState | None:
        """Lockstep wait: advance the world until ``pred`` holds at a reply (returns the
        telemetry) or ``budget_ms`` of vehicle time passed or the vehicle is dead (None).
        ``hint_ms``: advance to the first LOCAL_POSITION_NED at or after it; ``sync``: a
        barrier first if something was sent since the last reply."""
        clock = self._ls
        assert clock is not None
        start = clock.reached_ms
        if sync and clock.dirty and not clock.sync():
            self._lockstep_dead()
            return None
        while True:
            if self._stopped:
                return None
            st = self._state
            if pred(st):
                return st
            if clock.reached_ms - start >= budget_ms:
                return None
            if hint_ms is not None and hint_ms > clock.reached_ms:
                ok = clock.advance(hint_ms, on_state=True)
            else:
                ok = clock.advance(clock.reached_ms + clock.quantum_ms)
            if not ok:
                self._lockstep_dead()
                return None
