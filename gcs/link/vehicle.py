"""One vehicle link: the transport's frames decoded into :class:`TelemetryState`, heartbeat
timeout and recovery, commands with ACK matching, mode changes and velocity setpoints through
the vehicle's autopilot module (:mod:`gcs.autopilot`; PX4 until another one is detected).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from controller import frames
from gcs.autopilot import Autopilot, ModeId, autopilot_or_default
from gcs.link import telemetry
from gcs.link.commands import AckBook, CommandResult
from gcs.link.errors import (
    SIGNING_ERROR_BAD_KEY,
    SIGNING_ERROR_NO_KEY,
    LinkError,
    LockstepMismatch,
)
from gcs.link.lockstep import ADVERT_VALUE, REPLY_NAME, LockstepClock, LockstepGroup
from gcs.link.telemetry import TelemetryState
from gcs.link.transport import MavTransport
from gcs.link.vehicle_lockstep import LockstepMixin
from gcs.link.vehicle_params import ParamsMixin
from gcs.link.wire import DEFAULT_URL, GCS_COMPONENT_ID, GCS_SYSTEM_ID, mavlink

EventCallback = Callable[[str, str, dict[str, Any]], None]

#: at most one ``telemetry_invalid`` event per this many wall seconds (the count is exact)
INVALID_EVENT_PERIOD_S = 1.0
#: how long a send that nobody waits for keeps its claim on the command's next ACK (wall s)
NOWAIT_ACK_HOLD_S = 2.0


def _name(msg: Any) -> str:
    """A NAMED_VALUE_* message's name as text."""
    name = msg.name
    if isinstance(name, bytes):
        name = name.decode("ascii", "replace")
    return str(name).rstrip("\x00")


class VehicleLink(LockstepMixin, ParamsMixin):
    """One MAVLink connection to one vehicle.

    Threads: a receive thread (parses every frame, updates :class:`TelemetryState`, detects
    heartbeat timeout and recovery) and a heartbeat thread (GCS HEARTBEAT at ``1 Hz x
    time_scale`` wall, i.e. 1 Hz in vehicle time when the vehicle runs ``time_scale`` times
    faster than real time). All sends go through one lock; the caller's threads never block
    these two. Invalid telemetry is counted and reported, never applied (contract in
    :mod:`gcs.link.telemetry`); event ``telemetry_invalid`` (rate-limited) carries
    ``count``, ``reason`` and ``not_reported`` (invalid messages since the previous event).
    """

    def __init__(
        self,
        url: str = DEFAULT_URL,
        *,
        signing_key: bytes | None = None,
        tlog_path: str | Path | None = None,
        heartbeat_timeout_s: float = 3.0,
        time_scale: float = 1.0,
        on_event: EventCallback | None = None,
        source_system: int = GCS_SYSTEM_ID,
        source_component: int = GCS_COMPONENT_ID,
        lockstep: bool = False,
        lockstep_group: LockstepGroup | None = None,
    ) -> None:
        self.url = url
        #: lockstep: the fleet whose worlds advance with this one (joined at engagement)
        self._group = lockstep_group
        #: lockstep asked for (:meth:`engage_lockstep` after the first HEARTBEAT); the vehicle
        #: then runs on this station's grants and ``time_scale`` means nothing (1)
        self.lockstep_requested = bool(lockstep)
        self.time_scale = 1.0 if lockstep else max(float(time_scale), 1e-3)
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self._on_event = on_event
        self._signing_key = signing_key
        state_lock = threading.RLock()
        #: notified on every state update (generic :meth:`wait_for`)
        self._cond = threading.Condition(state_lock)
        #: notified only when a LOCAL_POSITION_NED is applied (or the link is lost / closed),
        #: so the control loop waiting for its next state is not woken by every other frame
        self._pos_cond = threading.Condition(state_lock)
        self._state = TelemetryState()
        self._acks = AckBook(source_system, source_component)
        self._t0 = time.monotonic()
        self._intervals: dict[int, float] = {}
        self._msg_count = 0
        self._invalid_reported = (0, -float("inf"))  # (count at last event, wall of it)
        self.sent_setpoints = 0
        #: recent STATUSTEXTs from the vehicle: (monotonic wall s, severity, text), newest last
        self.statustexts: list[tuple[float, int, str]] = []
        #: PARAM_VALUEs received: name -> (value, monotonic wall s of reception)
        self._params: dict[str, tuple[float, float]] = {}
        #: callables given every received frame (receive thread): :meth:`add_message_tap`
        self._taps: list[Callable[[Any, float], bool]] = []
        self._transport = MavTransport(
            url,
            on_message=self._handle,
            on_idle=self._check_heartbeat_timeout,
            heartbeat_period_wall_s=1.0 / self.time_scale,
            signing_key=signing_key,
            tlog_path=tlog_path,
            source_system=source_system,
            source_component=source_component,
        )
        self.conn = self._transport.conn
        self.tlog = self._transport.tlog
        #: the vehicle advertised lockstep (sitl-mock --lockstep)
        self.lockstep_advertised = False
        #: the engaged lockstep clock (None: wall clock)
        self._ls: LockstepClock | None = None
        if lockstep:  # a lockstep flight is recorded from its first grant (docs/lockstep.md)
            self._transport.tlog_enabled = False

    # ------------------------------------------------------------------ threads
    def start(self) -> None:
        """Start the receive and heartbeat threads (idempotent)."""
        self._transport.start()

    def close(self) -> None:
        """Stop threads, close the socket and the tlog."""
        self._transport.stop_event.set()
        with self._cond:
            self._cond.notify_all()
            self._pos_cond.notify_all()
        self._transport.close()

    def switch_tlog(self, tlog_path: str | Path | None) -> None:
        """Record this link's frames (both directions) into ``tlog_path`` from now on, the
        previous tlog closed (None: none): a station that keeps one link across flights gives
        each flight its own tlog (:mod:`gcs.link.shared`)."""
        self._transport.switch_tlog(tlog_path)
        self.tlog = self._transport.tlog

    def set_event_callback(self, on_event: EventCallback | None) -> None:
        """Where this link's events go from now on (None: nowhere)."""
        self._on_event = on_event

    @property
    def _stopped(self) -> bool:
        return self._transport.stop_event.is_set()

    @property
    def receiving(self) -> bool:
        """The receive thread is running (started and not stopped or dead)."""
        return self._transport.receiving

    @property
    def receive_errors(self) -> int:
        """Frames whose decoding raised (a bug; the receive thread survived them)."""
        return self._transport.callback_errors

    @property
    def autopilot(self) -> Autopilot:
        """The vehicle's autopilot module (PX4 until a HEARTBEAT names another one)."""
        return autopilot_or_default(self._state.autopilot)

    def _emit(self, kind: str, message: str, **data: Any) -> None:
        if self._on_event is not None:
            with contextlib.suppress(Exception):  # a UI callback must not kill this thread
                self._on_event(kind, message, data)

    def send_heartbeat(self) -> None:
        """One GCS HEARTBEAT (type GCS, autopilot INVALID)."""
        self._transport.send_heartbeat()

    def _check_heartbeat_timeout(self, now: float) -> None:
        if self._ls is not None:  # lockstep: the replies tell (LockstepClock.dead_wall_s)
            return
        timeout_wall = self.heartbeat_timeout_s / self.time_scale
        st = self._state
        if st.connected and not st.link_lost and st.heartbeat_wall is not None:
            age = now - st.heartbeat_wall
            if age > timeout_wall:
                with self._cond:
                    self._state = telemetry.apply(self._state, {"link_lost": True})
                    self._cond.notify_all()
                    self._pos_cond.notify_all()
                self._emit(
                    "link_lost",
                    f"no vehicle HEARTBEAT for {age * self.time_scale:.1f} s (vehicle time); "
                    "the vehicle's own failsafe is in charge",
                )

    def _handle(self, msg: Any, now: float) -> None:
        """Receive thread: decode one frame and apply it."""
        self._msg_count += 1
        for tap in self._taps:
            with contextlib.suppress(Exception):  # a protocol client must not kill this thread
                if tap(msg, now):
                    with self._cond:
                        self._cond.notify_all()
        if msg.get_type() == "NAMED_VALUE_INT" and _name(msg) == REPLY_NAME:
            self._on_lockstep(msg, now)
            return
        dec = telemetry.decode(msg, self._state, now)
        if dec is None:
            return
        if dec.ack is not None:
            self._acks.deliver(dec.ack)
        if dec.connected_to is not None:
            self._transport.set_target(*dec.connected_to)
        if dec.statustext is not None:
            sev, text = dec.statustext
            self.statustexts = [*self.statustexts[-49:], (now, sev, text)]
        if dec.param is not None:
            with self._cond:
                self._params[dec.param[0]] = (dec.param[1], now)
        dec.changes["messages"] = self._msg_count
        # events first: whoever waits for the state change then also finds its event
        for kind, text, data in dec.events:
            self._emit(kind, text, **data)
        with self._cond:
            self._state = telemetry.apply(self._state, dec.changes)
            self._cond.notify_all()  # cheap when nobody waits
            if "lpn_time_ms" in dec.changes:
                self._pos_cond.notify_all()
        if dec.link_regained:
            # not from this thread: the ACKs it waits for arrive through this thread
            threading.Thread(target=self.reapply_streams, name="mav-restream", daemon=True).start()
        if dec.invalid is not None:
            self._report_invalid(dec.invalid, now)

    def _on_lockstep(self, msg: Any, now: float) -> None:
        """A lockstep advertisement or reply (receive thread)."""
        if int(msg.value) == ADVERT_VALUE:
            self.lockstep_advertised = True
            with self._cond:
                self._cond.notify_all()
            return
        clock = self._ls
        if clock is None:
            return
        t_ms = int(msg.time_boot_ms)
        with self._cond:  # the reply carries the vehicle's clock like any state message
            vt = self._state.vehicle_time_ms
            if vt is None or t_ms >= vt:
                self._state = telemetry.apply(
                    self._state, {"vehicle_time_ms": t_ms, "vehicle_time_wall": now}
                )
        clock.on_reply(int(msg.value), t_ms, now)

    def _report_invalid(self, reason: str, now: float) -> None:
        count = self._state.invalid_count
        last_count, last_wall = self._invalid_reported
        if now - last_wall < INVALID_EVENT_PERIOD_S:
            return
        self._invalid_reported = (count, now)
        self._emit(
            "telemetry_invalid",
            f"invalid telemetry not applied: {reason} ({count} so far)",
            count=count,
            reason=reason,
            not_reported=count - last_count - 1,
        )

    # ------------------------------------------------------------------ state access
    def telemetry(self) -> TelemetryState:
        """A consistent copy of the latest telemetry (immutable dataclass)."""
        return self._state

    def wait_for(
        self, predicate: Callable[[TelemetryState], bool], timeout_wall_s: float
    ) -> TelemetryState | None:
        """Block until ``predicate(telemetry)`` holds (returns it) or the wall timeout (None).
        In lockstep the timeout is vehicle time and the wait advances the world."""
        self._refuse_unrequested_lockstep()
        if self._ls is not None:
            return self._ls_wait(predicate, timeout_wall_s * 1000.0)
        deadline = time.monotonic() + timeout_wall_s
        with self._cond:
            while True:
                if predicate(self._state):
                    return self._state
                left = deadline - time.monotonic()
                if left <= 0 or self._stopped:
                    return None
                self._cond.wait(min(left, 0.1))

    def wait_position(self, after_ms: float, timeout_wall_s: float) -> TelemetryState | None:
        """Block until a LOCAL_POSITION_NED with ``time_boot_ms >= after_ms`` (vehicle ms) has
        been applied (returns the telemetry then) or the wall timeout passes (None). Same
        result as ``wait_for(lambda s: s.lpn_time_ms >= after_ms, ...)``, but woken only by
        position frames: the control loop's wait, cheap at high telemetry rates. In lockstep
        the world advances to that position report (one grant), the timeout is vehicle time."""
        self._refuse_unrequested_lockstep()
        if self._ls is not None:
            return self._ls_wait(
                lambda s: s.lpn_time_ms is not None and s.lpn_time_ms >= after_ms,
                timeout_wall_s * 1000.0,
                hint_ms=after_ms,
                sync=False,
            )
        deadline = time.monotonic() + timeout_wall_s
        with self._cond:
            while True:
                st = self._state
                if st.lpn_time_ms is not None and st.lpn_time_ms >= after_ms:
                    return st
                left = deadline - time.monotonic()
                if left <= 0 or self._stopped:
                    return None
                self._pos_cond.wait(min(left, 0.1))

    def _refuse_unrequested_lockstep(self) -> None:
        if self.lockstep_advertised and not self.lockstep_requested:
            raise LockstepMismatch(
                f"the vehicle on {self.url} runs in lockstep (sitl-mock --lockstep) and waits "
                "for this station's grants: fly it with --lockstep"
            )

    def wait_heartbeat(self, timeout_wall_s: float) -> TelemetryState:
        """Wait for the first vehicle HEARTBEAT; a clear error if none comes (early, after
        2 s, when only frames failing our signature check arrive)."""
        t0 = time.monotonic()
        st = self.wait_for(
            lambda s: s.connected or (s.bad_signatures >= 5 and time.monotonic() - t0 > 2.0),
            timeout_wall_s,
        )
        if st is not None and not st.connected:
            raise LinkError(SIGNING_ERROR_BAD_KEY)
        if st is None:
            st = self._state
            if st.bad_signatures:
                raise LinkError(SIGNING_ERROR_BAD_KEY)
            raise LinkError(
                f"no vehicle HEARTBEAT on {self.url} within {timeout_wall_s:.1f} s "
                "(is the vehicle/SITL running and sending there?)"
            )
        return st

    # ------------------------------------------------------------------ commands
    def _send_command(self, command: int, p: list[float], confirmation: int) -> bool:
        st = self._state
        self._sent()
        return self._transport.send(
            lambda mav: mav.command_long_send(
                st.vehicle_sysid, st.vehicle_compid, command, confirmation, *p
            )
        )

    def command_long(
        self,
        command: int,
        params: tuple[float, ...] = (),
        *,
        timeout_wall_s: float = 1.0,
        retries: int = 3,
        accept_in_progress: bool = False,
    ) -> CommandResult:
        """Send COMMAND_LONG and wait for its COMMAND_ACK (re-sent with confirmation+1 on
        timeout). PX4 may answer one command with several ACKs: IN_PROGRESS ones are waited
        through, and the first final result wins. ACKs are matched to this call by command,
        target and time (:mod:`gcs.link.commands`), so concurrent callers each get their own.
        Raises :class:`LinkError` with a signing hint when no ACK ever comes although the
        vehicle is heard."""
        p = list(params) + [0.0] * (7 - len(params))
        if self._ls is not None:
            return self._command_lockstep(command, p, timeout_wall_s, retries, accept_in_progress)
        book = self._acks
        claim = book.claim(command)
        hold_s = 0.0
        try:
            for attempt in range(retries + 1):
                t_send = time.monotonic()
                self._send_command(command, p, attempt)
                deadline = t_send + timeout_wall_s
                hard_deadline = t_send + 5.0 * timeout_wall_s  # IN_PROGRESS extends up to this
                with book.cond:
                    n_seen = len(claim.results)
                    while True:
                        if claim.final is not None:
                            return CommandResult(
                                command, claim.final, tuple(claim.results), attempt + 1
                            )
                        if claim.results and accept_in_progress:
                            hold_s = max(0.0, hard_deadline - time.monotonic())
                            return CommandResult(
                                command, claim.results[-1], tuple(claim.results), attempt + 1
                            )
                        now = time.monotonic()
                        if len(claim.results) > n_seen:  # IN_PROGRESS: wait longer
                            n_seen = len(claim.results)
                            deadline = min(now + timeout_wall_s, hard_deadline)
                        left = deadline - now
                        if left <= 0:
                            break
                        book.cond.wait(min(left, 0.05))
                if claim.results:  # the vehicle is working on it: do not send it again
                    hold_s = max(0.0, hard_deadline - time.monotonic())
                    return CommandResult(
                        command, mavlink.MAV_RESULT_IN_PROGRESS, tuple(claim.results), attempt + 1
                    )
        finally:
            book.release(claim, hold_s=hold_s)
        st = self._state
        if st.connected and not st.link_lost:
            if st.frames_signed and self._signing_key is None:
                raise LinkError(SIGNING_ERROR_NO_KEY)
            if self._signing_key is not None and st.bad_signatures:
                raise LinkError(SIGNING_ERROR_BAD_KEY)
        return CommandResult(command, None, (), retries + 1)

    def _command_lockstep(
        self, command: int, p: list[float], budget_s: float, retries: int, accept_in_progress: bool
    ) -> CommandResult:
        """:meth:`command_long` in lockstep: each attempt waits ``budget_s`` of vehicle time
        (five times that while the vehicle answers IN_PROGRESS)."""
        book = self._acks
        claim = book.claim(command)
        try:
            for attempt in range(retries + 1):
                self._send_command(command, p, attempt)

                def answered() -> bool:
                    return claim.final is not None or (accept_in_progress and bool(claim.results))

                self._ls_wait(lambda _s: answered(), budget_s * 1000.0)
                if not answered() and claim.results:
                    self._ls_wait(lambda _s: answered(), 4.0 * budget_s * 1000.0)
                if claim.final is not None:
                    return CommandResult(command, claim.final, tuple(claim.results), attempt + 1)
                if claim.results:
                    return CommandResult(
                        command, claim.results[-1], tuple(claim.results), attempt + 1
                    )
        finally:
            book.release(claim, hold_s=0.0)
        return CommandResult(command, None, (), retries + 1)

    def send_command_nowait(self, command: int, params: tuple[float, ...] = ()) -> bool:
        """Send one COMMAND_LONG without waiting. Its ACK is absorbed by this send (for
        ``NOWAIT_ACK_HOLD_S``), so it is never mistaken for a later call's."""
        p = list(params) + [0.0] * (7 - len(params))
        self._acks.claim(command, hold_s=NOWAIT_ACK_HOLD_S / self.time_scale)
        return self._send_command(command, p, 0)

    def set_message_interval(
        self, msg_id: int, rate_hz: float, timeout_wall_s: float = 1.0
    ) -> CommandResult:
        """MAV_CMD_SET_MESSAGE_INTERVAL (rate in vehicle time)."""
        self._intervals[msg_id] = rate_hz
        interval_us = 1.0e6 / rate_hz if rate_hz > 0 else -1.0
        return self.command_long(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            (float(msg_id), interval_us),
            timeout_wall_s=timeout_wall_s,
        )

    def request_streams(
        self, rates_hz: dict[int, float], timeout_wall_s: float = 1.0
    ) -> dict[int, CommandResult]:
        """SET_MESSAGE_INTERVAL for each message id -> rate (Hz)."""
        return {
            mid: self.set_message_interval(mid, hz, timeout_wall_s) for mid, hz in rates_hz.items()
        }

    def reapply_streams(self, timeout_wall_s: float = 1.0) -> None:
        """Send the last requested intervals again (after a reconnection)."""
        for mid, hz in list(self._intervals.items()):
            self.set_message_interval(mid, hz, timeout_wall_s)

    def set_mode(
        self, mode: ModeId, *, timeout_wall_s: float = 3.0, ack_timeout_wall_s: float = 1.0
    ) -> tuple[bool, CommandResult]:
        """Request an autopilot mode (PX4: ``(main, sub)``) with MAV_CMD_DO_SET_MODE and
        confirm it from the following HEARTBEATs (an ACCEPTED ACK alone proves nothing).
        Returns (confirmed, ack)."""
        ap = self.autopilot
        hb_before = self._state.heartbeats
        res = self.command_long(
            mavlink.MAV_CMD_DO_SET_MODE,
            ap.set_mode_params(mode),
            timeout_wall_s=ack_timeout_wall_s,
        )
        if res.result is not None and not res.accepted:
            return False, res
        # the mode must show in a heartbeat sent after the command
        st = self.wait_for(
            lambda s: s.heartbeats > hb_before and ap.in_mode(s.custom_mode, mode),
            timeout_wall_s,
        )
        return st is not None, res

    def arm(
        self, arm: bool = True, *, force: bool = False, timeout_wall_s: float = 3.0
    ) -> tuple[bool, CommandResult]:
        """MAV_CMD_COMPONENT_ARM_DISARM, confirmed from HEARTBEAT base_mode. Six sends at most
        (the command or its ACK lost on a lossy link: at 20 % loss each way an attempt fails
        with p = 0.36, six in a row with p = 0.2 %); a re-sent arm to an armed vehicle is
        accepted again, so a lost ACK costs only time."""
        res = self.command_long(
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
            (1.0 if arm else 0.0, 21196.0 if force else 0.0),
            retries=5,
        )
        if res.result is not None and not res.accepted:
            return False, res
        st = self.wait_for(lambda s: s.armed == arm, timeout_wall_s)
        return st is not None, res

    def send_body_velocity_setpoint(self, u_flu: np.ndarray) -> bool:
        """One SET_POSITION_TARGET_LOCAL_NED in the autopilot's setpoint frame and mask (PX4:
        MAV_FRAME_BODY_NED, velocity + yaw rate, 1479) from a paper-frame input
        u = [u_x fwd, u_y left, u_z up, u_psi CCW] (m/s, rad/s), converted by
        ``controller.frames.command_to_body_ned_setpoint``."""
        vx, vy, vz, yaw_rate = frames.command_to_body_ned_setpoint(np.asarray(u_flu, dtype=float))
        ap = self.autopilot
        st = self._state
        if self._ls is not None:  # lockstep: the vehicle's clock (the payload is reproducible)
            t_ms = int(self._ls.reached_ms) & 0xFFFFFFFF
        else:
            t_ms = int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF
        self._sent()
        ok = self._transport.send(
            lambda mav: mav.set_position_target_local_ned_send(
                t_ms,
                st.vehicle_sysid,
                st.vehicle_compid,
                ap.setpoint_frame,
                ap.setpoint_type_mask,
                0.0,
                0.0,
                0.0,
                vx,
                vy,
                vz,
                0.0,
                0.0,
                0.0,
                0.0,
                yaw_rate,
            )
        )
        if ok:
            self.sent_setpoints += 1
        return ok

    # ------------------------------------------------------------------ other protocols
    def add_message_tap(self, tap: Callable[[Any, float], bool]) -> Callable[[], None]:
        """Give ``tap(msg, monotonic_wall_s)`` every received frame (on the receive thread,
        before it is decoded; keep it cheap) for a protocol client of its own (parameters,
        logs); a True return wakes :meth:`wait_for`, so the client waits with it. Returns
        the function removing the tap."""
        self._taps = [*self._taps, tap]

        def remove() -> None:
            self._taps = [t for t in self._taps if t is not tap]

        return remove

    def send_message(self, send: Callable[[Any], None]) -> bool:
        """Send what ``send(mav)`` builds (e.g. ``lambda mav: mav.log_request_list_send(...)``)
        through this link's lock (and, in lockstep, with the next wait's barrier)."""
        self._sent()
        return self._transport.send(send)

    def recent_statustext(self, since_wall: float) -> str:
        """The vehicle's STATUSTEXTs since ``since_wall`` (monotonic s), joined by '; '."""
        return "; ".join(t for (w, _s, t) in self.statustexts if w >= since_wall)
