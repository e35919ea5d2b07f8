"""Telemetry state of one vehicle and the decoding of received MAVLink messages into it.

Decoding is a table (:data:`HANDLERS`) from message type to a pure handler
``(msg, state, now) -> Decoded``; :func:`decode` adds what every message shares (source
filter, signature flag) and :func:`apply` builds the next state. No sockets, no threads.

Frames: everything stored is as it is on the wire (LOCAL_NED m, m/s; ATTITUDE rad, rad/s,
FRD). Conversion to the paper frame (ENU/FLU) happens only in ``controller.frames``;
:meth:`TelemetryState.state_enu` calls it.

Times: ``*_time_ms`` are vehicle time (the message's ``time_boot_ms``); ``*_wall`` are this
process's ``time.monotonic()`` at reception (s).

Invalid telemetry (contract): a LOCAL_POSITION_NED or ATTITUDE with a non-finite field, a
field beyond the bounds below, or a ``time_boot_ms`` earlier than the last one applied from
that message type is NOT applied: the state keeps its previous values (so its age grows and
the safety monitor's stale-telemetry rule acts on it), ``invalid_count`` grows and
``invalid_reason`` says why. One exception to the time rule: a step back of more than
:data:`REBOOT_BACKSTEP_MS` while the vehicle reports itself disarmed is a reboot and restarts
the time base (event ``vehicle_reboot``). Every field the decoder stores is therefore finite
and bounded, and :meth:`TelemetryState.state_enu` cannot fail on it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from controller import frames
from gcs.autopilot import autopilot_for
from gcs.link.commands import Ack
from gcs.link.errors import LinkError
from gcs.link.wire import mavlink

#: |position| beyond this (m, each LOCAL_POSITION_NED axis) is not a real estimate
MAX_POSITION_M = 1.0e5
#: |velocity| beyond this (m/s, each axis) is not a real estimate
MAX_VELOCITY_MPS = 1.0e3
#: |roll|, |pitch|, |yaw| beyond this (rad) is not an angle an autopilot reports ([-pi, pi])
MAX_ANGLE_RAD = 2.0 * math.pi
#: |roll/pitch/yaw speed| beyond this (rad/s, ~5700 deg/s) is not a multirotor's body rate
MAX_RATE_RAD_S = 100.0
#: a step back of time_boot_ms larger than this (ms) while disarmed is a vehicle reboot
REBOOT_BACKSTEP_MS = 5000

LANDED_STATE_NAMES = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}

#: (field, bound, unit) checked for each state message; all fields of the message, also the
#: ones not stored (a message with one garbage field is not trusted for the others)
FIELD_BOUNDS: dict[str, tuple[tuple[str, float, str], ...]] = {
    "LOCAL_POSITION_NED": (
        ("x", MAX_POSITION_M, "m"),
        ("y", MAX_POSITION_M, "m"),
        ("z", MAX_POSITION_M, "m"),
        ("vx", MAX_VELOCITY_MPS, "m/s"),
        ("vy", MAX_VELOCITY_MPS, "m/s"),
        ("vz", MAX_VELOCITY_MPS, "m/s"),
    ),
    "ATTITUDE": (
        ("roll", MAX_ANGLE_RAD, "rad"),
        ("pitch", MAX_ANGLE_RAD, "rad"),
        ("yaw", MAX_ANGLE_RAD, "rad"),
        ("rollspeed", MAX_RATE_RAD_S, "rad/s"),
        ("pitchspeed", MAX_RATE_RAD_S, "rad/s"),
        ("yawspeed", MAX_RATE_RAD_S, "rad/s"),
    ),
}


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
    vehicle_time_ms: int | None = None  # latest time_boot_ms applied (state messages)
    #: this process's time.monotonic() (s) when vehicle_time_ms last advanced (the engine's
    #: dead-link rule measures unscaled wall time since then)
    vehicle_time_wall: float | None = None
    frames_signed: bool = False  # the vehicle's frames carry a signature block
    bad_signatures: int = 0
    messages: int = 0
    #: state messages not applied (non-finite, absurd or time going backwards)
    invalid_count: int = 0
    #: why the last one was not applied ('' if none), e.g. "LOCAL_POSITION_NED: x = nan"
    invalid_reason: str = ""
    invalid_wall: float | None = None

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode_name(self) -> str:
        """Mode from the last HEARTBEAT, named by the vehicle's autopilot module
        (``custom N`` for an autopilot without one; ``UNKNOWN`` before a HEARTBEAT)."""
        if self.heartbeat_wall is None:
            return "UNKNOWN"
        return mode_name_of(self.autopilot, self.custom_mode)

    @property
    def landed_state_name(self) -> str:
        return LANDED_STATE_NAMES.get(self.landed_state, str(self.landed_state))

    @property
    def autopilot_name(self) -> str:
        if self.autopilot is None:
            return "none"
        ap = autopilot_for(self.autopilot)
        return ap.name if ap is not None else f"autopilot {self.autopilot}"

    @property
    def sensors_healthy(self) -> bool:
        """All present+enabled sensors report healthy (SYS_STATUS)."""
        mask = self.sensors_present & self.sensors_enabled
        return (self.sensors_health & mask) == mask

    def has_state(self) -> bool:
        return self.pos_ned is not None and self.vel_ned is not None and self.yaw_ned is not None

    def state_enu(self) -> np.ndarray:
        """Paper state x (8,) ENU/FLU from LOCAL_POSITION_NED + ATTITUDE (via controller.frames).
        Raises LinkError only when :meth:`has_state` is False; the decoder stores finite,
        bounded values only, so the conversion itself cannot fail."""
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
        latest time_boot_ms applied; wall age against now."""
        if not self.has_state() or self.lpn_wall is None or self.att_wall is None:
            return math.inf, math.inf
        vt = self.vehicle_time_ms if self.vehicle_time_ms is not None else 0
        age_vehicle = max(0.0, (vt - self.state_time_ms()) / 1000.0)
        age_wall = max(0.0, now_wall - min(self.lpn_wall, self.att_wall))
        return age_vehicle, age_wall


def mode_name_of(autopilot_id: int | None, custom_mode: int) -> str:
    """``custom_mode`` named by the autopilot module for ``autopilot_id``."""
    ap = autopilot_for(autopilot_id)
    return ap.mode_name(custom_mode) if ap is not None else f"custom {custom_mode}"


#: (kind, one-line message, data) for the link's event callback
LinkEvent = tuple[str, str, dict[str, Any]]


@dataclass
class Decoded:
    """What one message means: state changes, events, and the side effects the link acts on
    (an ACK to deliver, a vehicle to address, streams to request again, a STATUSTEXT)."""

    changes: dict[str, Any] = field(default_factory=dict)
    events: list[LinkEvent] = field(default_factory=list)
    #: the message was refused as invalid telemetry (reason); ``changes`` then only counts it
    invalid: str | None = None
    ack: Ack | None = None
    connected_to: tuple[int, int] | None = None
    link_regained: bool = False
    statustext: tuple[int, str] | None = None
    #: a PARAM_VALUE: (name, value as sent: a float, C-cast for integer types as ArduPilot
    #: sends them)
    param: tuple[str, float] | None = None


Handler = Callable[[Any, TelemetryState, float], "Decoded | None"]


def _on_bad_data(msg: Any, st: TelemetryState, _now: float) -> Decoded | None:
    if "signature" in str(getattr(msg, "reason", "")).lower():
        return Decoded({"bad_signatures": st.bad_signatures + 1})
    return None


def _on_heartbeat(msg: Any, st: TelemetryState, now: float) -> Decoded | None:
    if msg.type == mavlink.MAV_TYPE_GCS or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
        return None  # another ground station or a non-autopilot component
    src = (msg.get_srcSystem(), msg.get_srcComponent())
    if st.connected and src[1] != st.vehicle_compid:
        return None
    out = Decoded()
    upd = out.changes
    if not st.connected:
        upd.update(connected=True, vehicle_sysid=src[0], vehicle_compid=src[1])
        out.connected_to = src
        out.events.append(("connected", f"vehicle {src[0]}/{src[1]} found", {}))
    if st.link_lost:
        upd["link_lost"] = False
        out.link_regained = True
        out.events.append(("link_regained", "vehicle HEARTBEAT back: requesting streams again", {}))
    old_mode = st.mode_name if st.heartbeat_wall is not None else None
    new_mode = mode_name_of(msg.autopilot, msg.custom_mode)
    if old_mode != new_mode:
        text = f"mode {new_mode}" if old_mode is None else f"mode {old_mode} -> {new_mode}"
        out.events.append(("mode", text, {"mode": new_mode}))
    armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    if st.heartbeat_wall is not None and st.armed != armed:
        kind = "armed" if armed else "disarmed"
        out.events.append((kind, kind, {}))
    upd.update(
        vehicle_type=msg.type,
        autopilot=msg.autopilot,
        base_mode=msg.base_mode,
        custom_mode=msg.custom_mode,
        system_status=msg.system_status,
        heartbeat_wall=now,
        heartbeats=st.heartbeats + 1,
    )
    return out


def field_problem(msg: Any) -> str | None:
    """Why a state message's values are not a real estimate (None: they are)."""
    for name, bound, unit in FIELD_BOUNDS[msg.get_type()]:
        v = float(getattr(msg, name))
        if not math.isfinite(v):
            return f"{name} = {v}"
        if abs(v) > bound:
            return f"{name} = {v:.6g} (|{name}| > {bound:g} {unit})"
    return None


def _state_message(
    msg: Any, name: str, st: TelemetryState, last_ms: int | None, now: float
) -> Decoded:
    """Field and time rules for a state message ``name``: refused (``invalid`` names the
    message and why) or the time changes and reboot event to apply with its own changes."""
    problem = field_problem(msg)
    if problem is not None:
        return Decoded(invalid=f"{name}: {problem}")
    t = int(msg.time_boot_ms)
    out = Decoded()
    rebooted = not st.armed and last_ms is not None and last_ms - t > REBOOT_BACKSTEP_MS
    if last_ms is not None and t < last_ms and not rebooted:
        return Decoded(invalid=f"{name}: time_boot_ms went backwards ({t} < {last_ms} ms)")
    vt = st.vehicle_time_ms
    if vt is None or t >= vt:
        out.changes["vehicle_time_ms"] = t
        out.changes["vehicle_time_wall"] = now
    elif t + REBOOT_BACKSTEP_MS < vt and not st.armed:
        out.changes["vehicle_time_ms"] = t
        out.changes["vehicle_time_wall"] = now
        out.events.append(("vehicle_reboot", "vehicle time went backwards: vehicle rebooted?", {}))
    return out


def _on_local_position(msg: Any, st: TelemetryState, now: float) -> Decoded:
    out = _state_message(msg, "LOCAL_POSITION_NED", st, st.lpn_time_ms, now)
    if out.invalid is not None:
        return out
    out.changes.update(
        pos_ned=(float(msg.x), float(msg.y), float(msg.z)),
        vel_ned=(float(msg.vx), float(msg.vy), float(msg.vz)),
        lpn_time_ms=int(msg.time_boot_ms),
        lpn_wall=now,
    )
    return out


def _on_attitude(msg: Any, st: TelemetryState, now: float) -> Decoded:
    out = _state_message(msg, "ATTITUDE", st, st.att_time_ms, now)
    if out.invalid is not None:
        return out
    out.changes.update(
        roll=float(msg.roll),
        pitch=float(msg.pitch),
        yaw_ned=float(msg.yaw),
        yawspeed_ned=float(msg.yawspeed),
        att_time_ms=int(msg.time_boot_ms),
        att_wall=now,
    )
    return out


def _on_extended_sys_state(msg: Any, st: TelemetryState, now: float) -> Decoded:
    out = Decoded({"landed_state": int(msg.landed_state), "ess_wall": now})
    if msg.landed_state != st.landed_state:
        name = LANDED_STATE_NAMES.get(msg.landed_state, str(msg.landed_state))
        out.events.append(("landed_state", f"landed state {name}", {"landed_state": name}))
    return out


def _on_sys_status(msg: Any, _st: TelemetryState, now: float) -> Decoded:
    return Decoded(
        {
            "sensors_present": int(msg.onboard_control_sensors_present),
            "sensors_enabled": int(msg.onboard_control_sensors_enabled),
            "sensors_health": int(msg.onboard_control_sensors_health),
            "sys_status_wall": now,
            "battery_voltage_v": (
                msg.voltage_battery / 1000.0 if msg.voltage_battery != 65535 else None
            ),
            "battery_remaining_pct": (
                int(msg.battery_remaining) if msg.battery_remaining >= 0 else None
            ),
        }
    )


def _on_command_ack(msg: Any, _st: TelemetryState, now: float) -> Decoded:
    return Decoded(
        ack=Ack(
            command=int(msg.command),
            result=int(msg.result),
            # MAVLink 2 extension fields: 0 when the sender leaves them unset
            target_system=int(getattr(msg, "target_system", 0) or 0),
            target_component=int(getattr(msg, "target_component", 0) or 0),
            wall=now,
        )
    )


def _on_statustext(msg: Any, _st: TelemetryState, _now: float) -> Decoded:
    raw = msg.text
    text = raw if isinstance(raw, str) else bytes(raw).decode("utf-8", "replace")
    text = text.rstrip("\x00")
    severity = int(msg.severity)
    return Decoded(
        events=[("statustext", text, {"severity": severity})], statustext=(severity, text)
    )


def _on_param_value(msg: Any, _st: TelemetryState, _now: float) -> Decoded | None:
    raw = msg.param_id
    name = raw if isinstance(raw, str) else bytes(raw).decode("ascii", "replace")
    value = float(msg.param_value)
    if not math.isfinite(value):
        return None
    return Decoded(param=(name.rstrip("\x00"), value))


#: message type -> handler; the rest is only logged (keeps the receive thread cheap)
HANDLERS: dict[str, Handler] = {
    "BAD_DATA": _on_bad_data,
    "HEARTBEAT": _on_heartbeat,
    "LOCAL_POSITION_NED": _on_local_position,
    "ATTITUDE": _on_attitude,
    "EXTENDED_SYS_STATE": _on_extended_sys_state,
    "SYS_STATUS": _on_sys_status,
    "COMMAND_ACK": _on_command_ack,
    "STATUSTEXT": _on_statustext,
    "PARAM_VALUE": _on_param_value,
}


def decode(msg: Any, st: TelemetryState, now: float) -> Decoded | None:
    """What ``msg`` (a pymavlink message received at monotonic ``now``) means for state ``st``;
    None when it is ignored (a type not in :data:`HANDLERS`, another system once connected,
    another GCS). An invalid state message gives ``Decoded.invalid`` and only the counters."""
    mtype = msg.get_type()
    handler = HANDLERS.get(mtype)
    if handler is None:
        return None
    if mtype == "BAD_DATA":
        return handler(msg, st, now)
    if st.connected and msg.get_srcSystem() != st.vehicle_sysid:
        return None
    out = handler(msg, st, now)
    if out is None:
        return None
    if out.invalid is not None:
        out.changes = {
            "invalid_count": st.invalid_count + 1,
            "invalid_reason": out.invalid,
            "invalid_wall": now,
        }
        out.events = []
    header = getattr(msg, "_header", None)
    if header is not None and (header.incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED):
        out.changes["frames_signed"] = True
    return out


_STATE_FIELDS = frozenset(f.name for f in fields(TelemetryState))


def apply(state: TelemetryState, changes: dict[str, Any]) -> TelemetryState:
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
