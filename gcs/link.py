"""MAVLink connection to one vehicle (pymavlink): receive thread, GCS heartbeat thread,
telemetry state, commands with ACK waiting, PX4 mode handling, optional MAVLink 2 signing,
and a two-direction telemetry log (.tlog).

Frames: everything this module stores is as it is on the wire (LOCAL_NED m, m/s; ATTITUDE
rad, FRD). Conversion to the paper frame (ENU/FLU) happens only in ``controller.frames``;
:meth:`TelemetryState.state_enu` calls it.

Times: ``*_time_ms`` are vehicle time (the message's ``time_boot_ms``); ``*_wall`` are this
process's ``time.monotonic()`` at reception (s).
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 framing (needed for signing); before mavutil

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from controller import frames  # noqa: E402
from mavcommon import signing  # noqa: E402
from mavcommon.tlog import TlogWriter  # noqa: E402

mavlink = mavutil.mavlink

#: Default connection: where PX4 SITL (and the bundled mock) send their onboard/API link.
DEFAULT_URL = "udpin:127.0.0.1:14540"
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER

from mavcommon.px4 import (  # noqa: E402
    MODE_HOLD,
    MODE_LAND,
    MODE_OFFBOARD,
    px4_custom_mode,
    px4_mode_name,
)

LANDED_STATE_NAMES = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}
ACK_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}
#: type_mask for velocity + yaw-rate setpoints (ignore position, acceleration, yaw).
VELOCITY_YAWRATE_TYPE_MASK = 1479  # 0x05C7
MAV_FRAME_BODY_NED = 8

SIGNING_ERROR_NO_KEY = "vehicle rejects unsigned commands: check --signing-key"
SIGNING_ERROR_BAD_KEY = "vehicle frames fail our signature check: check --signing-key"


#: Message types the receive thread decodes into TelemetryState; the rest are only logged.
_HANDLED_TYPES = frozenset(
    {
        "BAD_DATA",
        "HEARTBEAT",
        "LOCAL_POSITION_NED",
        "ATTITUDE",
        "EXTENDED_SYS_STATE",
        "SYS_STATUS",
        "COMMAND_ACK",
        "STATUSTEXT",
    }
)


class LinkError(RuntimeError):
    """A link-level failure with a one-line operator-readable reason."""


def load_signing_key(path: str | Path) -> bytes:
    """MAVLink 2 secret key (32 bytes) = SHA-256 of the one-line passphrase in ``path``
    (:mod:`mavcommon.signing`, the one derivation both sides use); LinkError on a bad file."""
    try:
        return signing.load_signing_key(path)
    except signing.SigningKeyError as exc:
        raise LinkError(str(exc)) from None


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
class TelemetryState:
    """Latest telemetry of the vehicle (wire frames; see module docstring for time units)."""

    connected: bool = False
    link_lost: bool = False
    vehicle_sysid: int = 0
    vehicle_compid: int = 0
    vehicle_type: int | None = None
    autopilot: int | None = None
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    heartbeat_wall: float | None = None
    heartbeats: int = 0
    pos_ned: tuple[float, float, float] | None = None
    vel_ned: tuple[float, float, float] | None = None
    lpn_time_ms: int | None = None
    lpn_wall: float | None = None
    roll: float = 0.0
    pitch: float = 0.0
    yaw_ned: float | None = None
    yawspeed_ned: float = 0.0
    att_time_ms: int | None = None
    att_wall: float | None = None
    landed_state: int = 0
    ess_wall: float | None = None
    sensors_present: int = 0
    sensors_health: int = 0
    sensors_enabled: int = 0
    sys_status_wall: float | None = None
    battery_voltage_v: float | None = None
    battery_remaining_pct: int | None = None
    vehicle_time_ms: int | None = None  # latest time_boot_ms seen in any message
    vehicle_time_wall: float | None = None
    frames_signed: bool = False  # the vehicle's frames carry a signature block
    bad_signatures: int = 0
    messages: int = 0

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode_name(self) -> str:
        if self.heartbeat_wall is None:
            return "UNKNOWN"
        if self.autopilot == mavlink.MAV_AUTOPILOT_PX4 or (
            self.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        ):
            return px4_mode_name(self.custom_mode)
        return f"custom {self.custom_mode}"

    @property
    def landed_state_name(self) -> str:
        return LANDED_STATE_NAMES.get(self.landed_state, str(self.landed_state))

    @property
    def autopilot_name(self) -> str:
        names = {mavlink.MAV_AUTOPILOT_PX4: "PX4", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot"}
        if self.autopilot is None:
            return "none"
        return names.get(self.autopilot, f"autopilot {self.autopilot}")

    @property
    def sensors_healthy(self) -> bool:
        """All present+enabled sensors report healthy (SYS_STATUS)."""
        mask = self.sensors_present & self.sensors_enabled
        return (self.sensors_health & mask) == mask

    def has_state(self) -> bool:
        return self.pos_ned is not None and self.vel_ned is not None and self.yaw_ned is not None

    def state_enu(self) -> np.ndarray:
        """Paper state x (8,) ENU/FLU from LOCAL_POSITION_NED + ATTITUDE (via controller.frames)."""
        if not self.has_state():
            raise LinkError("no LOCAL_POSITION_NED/ATTITUDE telemetry yet")
        return frames.state_from_ned(
            np.array(self.pos_ned), np.array(self.vel_ned), float(self.yaw_ned), self.yawspeed_ned
        )

    def state_time_ms(self) -> int:
        """Vehicle time (ms) of the oldest part of the state (position or attitude)."""
        return min(self.lpn_time_ms or 0, self.att_time_ms or 0)

    def state_age(self, now_wall: float) -> tuple[float, float]:
        """(vehicle-time age s, wall age s) of the state: vehicle age is measured against the
        latest time_boot_ms seen in any message; wall age against now."""
        if not self.has_state() or self.lpn_wall is None or self.att_wall is None:
            return math.inf, math.inf
        vt = self.vehicle_time_ms if self.vehicle_time_ms is not None else 0
        age_vehicle = max(0.0, (vt - self.state_time_ms()) / 1000.0)
        age_wall = max(0.0, now_wall - min(self.lpn_wall, self.att_wall))
        return age_vehicle, age_wall


_STATE_FIELDS = frozenset(f.name for f in fields(TelemetryState))


def _updated(state: TelemetryState, changes: dict[str, Any]) -> TelemetryState:
    """``dataclasses.replace(state, **changes)`` at a fraction of its cost (this runs for every
    received frame, on the receive thread that shares the GIL with the control loop):
    TelemetryState has no ``__post_init__`` and no derived fields, so a new instance holding a
    copy of the old field dict updated with ``changes`` is exactly what ``replace`` builds."""
    if not changes.keys() <= _STATE_FIELDS:
        raise TypeError(f"not TelemetryState fields: {sorted(changes.keys() - _STATE_FIELDS)}")
    new = object.__new__(TelemetryState)
    new.__dict__.update(state.__dict__)
    new.__dict__.update(changes)
    return new


EventCallback = Callable[[str, str, dict[str, Any]], None]


class VehicleLink:
    """One MAVLink connection to one vehicle.

    Threads: a receive thread (parses every frame, updates :class:`TelemetryState`, detects
    heartbeat timeout and recovery) and a heartbeat thread (GCS HEARTBEAT at ``1 Hz x
    time_scale`` wall, i.e. 1 Hz in vehicle time when the vehicle runs ``time_scale`` times
    faster than real time). All sends go through one lock; the caller's threads never block
    these two.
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
    ) -> None:
        self.url = url
        self.time_scale = max(float(time_scale), 1e-3)
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self._on_event = on_event
        self._signing_key = signing_key
        self._send_lock = threading.RLock()
        state_lock = threading.RLock()
        #: notified on every state update (generic :meth:`wait_for`)
        self._cond = threading.Condition(state_lock)
        #: notified only when a LOCAL_POSITION_NED arrives (or the link is lost / closed), so
        #: the control loop waiting for its next state is not woken by every other frame
        self._pos_cond = threading.Condition(state_lock)
        self._state = TelemetryState()
        self._acks: dict[int, list[tuple[float, int]]] = {}
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._t0 = time.monotonic()
        self._intervals: dict[int, float] = {}
        self.sent_setpoints = 0
        self._msg_count = 0
        #: recent STATUSTEXTs from the vehicle: (monotonic wall s, severity, text), newest last
        self.statustexts: list[tuple[float, int, str]] = []
        try:
            self.conn = mavutil.mavlink_connection(
                url,
                source_system=source_system,
                source_component=source_component,
                dialect="common",
                autoreconnect=True,
                robust_parsing=True,
            )
        except Exception as exc:  # pymavlink raises many types for a bad device string
            raise LinkError(f"cannot open MAVLink connection {url!r}: {exc}") from exc
        self.tlog: TlogWriter | None = None
        if tlog_path is not None:
            # incoming frames are written by the receive thread (mavutil's own logfile hook
            # is skipped by its UDP classes), outgoing ones by the send callback
            self.tlog = TlogWriter(tlog_path)
        self.conn.mav.set_send_callback(self._on_sent)
        if signing_key is not None:
            self.conn.setup_signing(bytes(signing_key), sign_outgoing=True)

    # ------------------------------------------------------------------ threads
    def start(self) -> None:
        """Start the receive and heartbeat threads (idempotent)."""
        if self._threads:
            return
        for target, name in (
            (self._recv_loop, "mav-recv"),
            (self._heartbeat_loop, "mav-heartbeat"),
        ):
            th = threading.Thread(target=target, name=name, daemon=True)
            th.start()
            self._threads.append(th)

    def close(self) -> None:
        """Stop threads, close the socket and the tlog."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
            self._pos_cond.notify_all()
        for th in self._threads:
            th.join(timeout=2.0)
        self._threads.clear()
        with self._send_lock, contextlib.suppress(Exception):
            self.conn.close()
        if self.tlog is not None:
            self.tlog.close()

    def _emit(self, kind: str, message: str, **data: Any) -> None:
        if self._on_event is not None:
            with contextlib.suppress(Exception):  # a UI callback must not kill this thread
                self._on_event(kind, message, data)

    def _on_sent(self, msg: Any) -> None:
        if self.tlog is not None:
            self.tlog.write_frame(msg.get_msgbuf())

    def _heartbeat_loop(self) -> None:
        period = 1.0 / self.time_scale
        while not self._stop.is_set():
            self.send_heartbeat()
            self._stop.wait(period)

    def send_heartbeat(self) -> None:
        """One GCS HEARTBEAT (type GCS, autopilot INVALID)."""
        self._send(
            lambda mav: mav.heartbeat_send(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
            )
        )

    def _send(self, fn: Callable[[Any], None]) -> bool:
        with self._send_lock:
            if self._stop.is_set():
                return False
            try:
                fn(self.conn.mav)
                return True
            except OSError:
                return False

    def _recv_loop(self) -> None:
        hb_timeout_wall = self.heartbeat_timeout_s / self.time_scale
        # Parsing shares state with sending only through MAVLink 2 signing (the signing
        # timestamp); without a key, receive without the send lock so a setpoint never waits
        # behind a burst of incoming frames being decoded.
        parse_lock: contextlib.AbstractContextManager[Any] = (
            self._send_lock if self._signing_key is not None else contextlib.nullcontext()
        )
        while not self._stop.is_set():
            try:
                with parse_lock:
                    msg = self.conn.recv_msg()
            except Exception:
                msg = None
            if msg is None:
                self._check_heartbeat_timeout(hb_timeout_wall)
                try:
                    self.conn.select(0.02)
                except Exception:
                    time.sleep(0.02)
                continue
            self._handle(msg)

    def _check_heartbeat_timeout(self, timeout_wall: float) -> None:
        st = self._state
        if st.connected and not st.link_lost and st.heartbeat_wall is not None:
            age = time.monotonic() - st.heartbeat_wall
            if age > timeout_wall:
                with self._cond:
                    self._state = _updated(self._state, {"link_lost": True})
                    self._cond.notify_all()
                    self._pos_cond.notify_all()
                self._emit(
                    "link_lost",
                    f"no vehicle HEARTBEAT for {age * self.time_scale:.1f} s (vehicle time); "
                    "the vehicle's own failsafe is in charge",
                )

    def _handle(self, msg: Any) -> None:
        now = time.monotonic()
        mtype = msg.get_type()
        if self.tlog is not None and mtype != "BAD_DATA":
            self.tlog.write_frame(msg.get_msgbuf())
        self._msg_count += 1
        if mtype not in _HANDLED_TYPES:
            return  # logged only: keep the receive thread cheap (it shares the GIL)
        st = self._state
        upd: dict[str, Any] = {"messages": self._msg_count}
        if mtype == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            if "signature" in reason.lower():
                upd["bad_signatures"] = st.bad_signatures + 1
            with self._cond:
                self._state = _updated(self._state, upd)
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if st.connected and src[0] != st.vehicle_sysid:
            return
        header = getattr(msg, "_header", None)
        if header is not None and (header.incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED):
            upd["frames_signed"] = True
        tb = getattr(msg, "time_boot_ms", None)
        if tb is not None and (st.vehicle_time_ms is None or tb >= st.vehicle_time_ms):
            upd["vehicle_time_ms"] = int(tb)
            upd["vehicle_time_wall"] = now
        elif tb is not None and st.vehicle_time_ms is not None and tb + 5000 < st.vehicle_time_ms:
            upd["vehicle_time_ms"] = int(tb)  # vehicle rebooted
            upd["vehicle_time_wall"] = now
            self._emit("vehicle_reboot", "vehicle time went backwards: vehicle rebooted?")
        events: list[tuple[str, str, dict[str, Any]]] = []
        if mtype == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return  # another ground station or a non-autopilot component
            if st.connected and src[1] != st.vehicle_compid:
                return
            if not st.connected:
                upd.update(connected=True, vehicle_sysid=src[0], vehicle_compid=src[1])
                self.conn.target_system, self.conn.target_component = src
                events.append(("connected", f"vehicle {src[0]}/{src[1]} found", {}))
            if st.link_lost:
                upd["link_lost"] = False
                events.append(
                    ("link_regained", "vehicle HEARTBEAT back: requesting streams again", {})
                )
                # not from this thread: the ACKs it waits for arrive through this thread
                threading.Thread(
                    target=self.reapply_streams, name="mav-restream", daemon=True
                ).start()
            old_mode = px4_mode_name(st.custom_mode) if st.heartbeat_wall is not None else None
            new_mode = px4_mode_name(msg.custom_mode)
            if old_mode != new_mode:
                events.append(("mode", f"mode {old_mode} -> {new_mode}", {"mode": new_mode}))
            was_armed = bool(st.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if st.heartbeat_wall is not None and was_armed != armed:
                events.append(
                    ("armed" if armed else "disarmed", "armed" if armed else "disarmed", {})
                )
            upd.update(
                vehicle_type=msg.type,
                autopilot=msg.autopilot,
                base_mode=msg.base_mode,
                custom_mode=msg.custom_mode,
                system_status=msg.system_status,
                heartbeat_wall=now,
                heartbeats=st.heartbeats + 1,
            )
        elif mtype == "LOCAL_POSITION_NED":
            upd.update(
                pos_ned=(msg.x, msg.y, msg.z),
                vel_ned=(msg.vx, msg.vy, msg.vz),
                lpn_time_ms=int(msg.time_boot_ms),
                lpn_wall=now,
            )
        elif mtype == "ATTITUDE":
            upd.update(
                roll=msg.roll,
                pitch=msg.pitch,
                yaw_ned=msg.yaw,
                yawspeed_ned=msg.yawspeed,
                att_time_ms=int(msg.time_boot_ms),
                att_wall=now,
            )
        elif mtype == "EXTENDED_SYS_STATE":
            if msg.landed_state != st.landed_state:
                name = LANDED_STATE_NAMES.get(msg.landed_state, str(msg.landed_state))
                events.append(("landed_state", f"landed state {name}", {"landed_state": name}))
            upd.update(landed_state=msg.landed_state, ess_wall=now)
        elif mtype == "SYS_STATUS":
            upd.update(
                sensors_present=msg.onboard_control_sensors_present,
                sensors_enabled=msg.onboard_control_sensors_enabled,
                sensors_health=msg.onboard_control_sensors_health,
                sys_status_wall=now,
                battery_voltage_v=(
                    msg.voltage_battery / 1000.0 if msg.voltage_battery != 65535 else None
                ),
                battery_remaining_pct=(
                    msg.battery_remaining if msg.battery_remaining >= 0 else None
                ),
            )
        elif mtype == "COMMAND_ACK":
            with self._cond:
                self._acks.setdefault(int(msg.command), []).append((now, int(msg.result)))
        elif mtype == "STATUSTEXT":
            text = (
                msg.text
                if isinstance(msg.text, str)
                else bytes(msg.text).decode("utf-8", "replace")
            )
            text = text.rstrip("\x00")
            self.statustexts = [*self.statustexts[-49:], (now, int(msg.severity), text)]
            events.append(("statustext", text, {"severity": int(msg.severity)}))
        with self._cond:
            self._state = _updated(self._state, upd)
            self._cond.notify_all()  # cheap when nobody waits
            if mtype == "LOCAL_POSITION_NED":
                self._pos_cond.notify_all()
        for kind, text, data in events:
            self._emit(kind, text, **data)

    # ------------------------------------------------------------------ state access
    def telemetry(self) -> TelemetryState:
        """A consistent copy of the latest telemetry (immutable dataclass)."""
        return self._state

    def wait_for(
        self, predicate: Callable[[TelemetryState], bool], timeout_wall_s: float
    ) -> TelemetryState | None:
        """Block until ``predicate(telemetry)`` holds (returns it) or the wall timeout (None)."""
        deadline = time.monotonic() + timeout_wall_s
        with self._cond:
            while True:
                if predicate(self._state):
                    return self._state
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    return None
                self._cond.wait(min(left, 0.1))

    def wait_position(self, after_ms: float, timeout_wall_s: float) -> TelemetryState | None:
        """Block until a LOCAL_POSITION_NED with ``time_boot_ms >= after_ms`` (vehicle ms) has
        arrived (returns the telemetry then) or the wall timeout passes (None). Same result as
        ``wait_for(lambda s: s.lpn_time_ms >= after_ms, ...)``, but woken only by position
        frames: the control loop's wait, cheap at high telemetry rates."""
        deadline = time.monotonic() + timeout_wall_s
        with self._cond:
            while True:
                st = self._state
                if st.lpn_time_ms is not None and st.lpn_time_ms >= after_ms:
                    return st
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    return None
                self._pos_cond.wait(min(left, 0.1))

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
        through, and the first final result wins. Raises :class:`LinkError` with a signing
        hint when no ACK ever comes although the vehicle is heard."""
        p = list(params) + [0.0] * (7 - len(params))
        seen: list[int] = []
        st = self._state
        for attempt in range(retries + 1):
            t_send = time.monotonic()
            with self._cond:
                self._acks[command] = []
            self._send(
                lambda mav, a=attempt: mav.command_long_send(
                    st.vehicle_sysid, st.vehicle_compid, command, a, *p
                )
            )
            deadline = t_send + timeout_wall_s
            hard_deadline = t_send + 5.0 * timeout_wall_s  # IN_PROGRESS extends up to this
            n_this = 0
            with self._cond:
                while True:
                    acks = [r for (_t, r) in self._acks.get(command, [])]
                    for r in acks[n_this:]:
                        seen.append(r)
                        if r == mavlink.MAV_RESULT_IN_PROGRESS:
                            deadline = min(time.monotonic() + timeout_wall_s, hard_deadline)
                    n_this = len(acks)
                    final = [r for r in acks if r != mavlink.MAV_RESULT_IN_PROGRESS]
                    if final:
                        return CommandResult(command, final[0], tuple(seen), attempt + 1)
                    if acks and accept_in_progress:
                        return CommandResult(command, acks[-1], tuple(seen), attempt + 1)
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._cond.wait(min(left, 0.05))
            if n_this:  # the vehicle is working on it: do not send it again
                return CommandResult(
                    command, mavlink.MAV_RESULT_IN_PROGRESS, tuple(seen), attempt + 1
                )
        st = self._state
        if not seen and st.connected and not st.link_lost:
            if st.frames_signed and self._signing_key is None:
                raise LinkError(SIGNING_ERROR_NO_KEY)
            if self._signing_key is not None and st.bad_signatures:
                raise LinkError(SIGNING_ERROR_BAD_KEY)
        return CommandResult(command, None, tuple(seen), retries + 1)

    def send_command_nowait(self, command: int, params: tuple[float, ...] = ()) -> bool:
        """Send one COMMAND_LONG without waiting (its ACKs are still recorded)."""
        p = list(params) + [0.0] * (7 - len(params))
        st = self._state
        with self._cond:
            self._acks[command] = []
        return self._send(
            lambda mav: mav.command_long_send(st.vehicle_sysid, st.vehicle_compid, command, 0, *p)
        )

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
        self, mode: tuple[int, int], *, timeout_wall_s: float = 3.0, ack_timeout_wall_s: float = 1.0
    ) -> tuple[bool, CommandResult]:
        """Request a PX4 (main, sub) mode with MAV_CMD_DO_SET_MODE and confirm it from the
        following HEARTBEATs (an ACCEPTED ACK alone proves nothing). Returns (confirmed, ack)."""
        main, sub = mode
        target = px4_custom_mode(main, sub)
        hb_before = self._state.heartbeats
        res = self.command_long(
            mavlink.MAV_CMD_DO_SET_MODE,
            (float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)),
            timeout_wall_s=ack_timeout_wall_s,
        )
        if res.result is not None and not res.accepted:
            return False, res
        # the mode must show in a heartbeat sent after the command
        st = self.wait_for(
            lambda s: s.heartbeats > hb_before and (s.custom_mode & 0xFFFF0000) == target,
            timeout_wall_s,
        )
        return st is not None, res

    def arm(
        self, arm: bool = True, *, force: bool = False, timeout_wall_s: float = 3.0
    ) -> tuple[bool, CommandResult]:
        """MAV_CMD_COMPONENT_ARM_DISARM, confirmed from HEARTBEAT base_mode."""
        res = self.command_long(
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0 if arm else 0.0, 21196.0 if force else 0.0)
        )
        if res.result is not None and not res.accepted:
            return False, res
        st = self.wait_for(lambda s: s.armed == arm, timeout_wall_s)
        return st is not None, res

    def send_body_velocity_setpoint(self, u_flu: np.ndarray) -> bool:
        """One SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_BODY_NED, velocity + yaw rate (mask
        1479) from a paper-frame input u = [u_x fwd, u_y left, u_z up, u_psi CCW] (m/s, rad/s),
        converted by ``controller.frames.command_to_body_ned_setpoint``."""
        vx, vy, vz, yaw_rate = frames.command_to_body_ned_setpoint(np.asarray(u_flu, dtype=float))
        st = self._state
        t_ms = int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF
        ok = self._send(
            lambda mav: mav.set_position_target_local_ned_send(
                t_ms,
                st.vehicle_sysid,
                st.vehicle_compid,
                MAV_FRAME_BODY_NED,
                VELOCITY_YAWRATE_TYPE_MASK,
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

    def recent_statustext(self, since_wall: float) -> str:
        """The vehicle's STATUSTEXTs since ``since_wall`` (monotonic s), joined by '; '."""
        return "; ".join(t for (w, _s, t) in self.statustexts if w >= since_wall)

    def vehicle_now_ms(self) -> float | None:
        """Estimate of the vehicle's current time (ms): the latest time_boot_ms plus the wall
        time since it arrived, scaled by ``time_scale``."""
        st = self._state
        if st.vehicle_time_ms is None or st.vehicle_time_wall is None:
            return None
        return (
            st.vehicle_time_ms
            + (time.monotonic() - st.vehicle_time_wall) * 1000.0 * self.time_scale
        )


__all__ = [
    "DEFAULT_URL",
    "MODE_HOLD",
    "MODE_LAND",
    "MODE_OFFBOARD",
    "CommandResult",
    "LinkError",
    "TelemetryState",
    "TlogWriter",
    "VehicleLink",
    "load_signing_key",
    "px4_custom_mode",
    "px4_mode_name",
]
