"""MAVLink 2 I/O of the mock: UDP links, the single-threaded event loop, telemetry, commands.

One UDP socket per link, bound to ``listen`` (PX4: 14580 API link, 18570 GCS link). Each link
sends to its ``out`` address until someone sends it a valid frame; then it replies to the last
sender, as PX4 does. Everything runs in one thread: ``select`` with a timeout until the next
scheduled message (no busy wait). Simulated time ``t = speed * wall elapsed``; all messages
carry simulated time (``time_boot_ms``/``time_usec``) and all rates are in simulated time.
"""

from __future__ import annotations

import contextlib
import heapq
import math
import os
import select
import signal
import socket
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from controller import frames
from controller.model import QuadModel
from mavcommon.signing import allow_unsigned, signing_timestamp_now

from . import vehicle as V
from .log import FlightLog
from .params import ParamError, ParamStore, decode_wire, encode_wire
from .plant import PlantParams

EARTH_RADIUS_M = 6378137.0

# message ids
HEARTBEAT, SYS_STATUS, SYSTEM_TIME, GPS_RAW_INT = 0, 1, 2, 24
ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT = 30, 31, 32, 33
VFR_HUD, ALTITUDE, BATTERY_STATUS, AUTOPILOT_VERSION = 74, 141, 147, 148
HOME_POSITION, EXTENDED_SYS_STATE = 242, 245

#: Default stream rates (Hz, simulated time). API link ~ PX4 "onboard" mode, GCS ~ "normal".
DEFAULT_RATES_API: dict[int, float] = {
    HEARTBEAT: 1.0, SYS_STATUS: 5.0, SYSTEM_TIME: 1.0, GPS_RAW_INT: 5.0, ATTITUDE: 50.0,
    ATTITUDE_QUATERNION: 50.0, LOCAL_POSITION_NED: 50.0, GLOBAL_POSITION_INT: 50.0,
    VFR_HUD: 10.0, ALTITUDE: 10.0, BATTERY_STATUS: 1.0, HOME_POSITION: 0.5,
    EXTENDED_SYS_STATE: 5.0,
}
DEFAULT_RATES_GCS: dict[int, float] = {
    HEARTBEAT: 1.0, SYS_STATUS: 1.0, SYSTEM_TIME: 1.0, GPS_RAW_INT: 1.0, ATTITUDE: 15.0,
    ATTITUDE_QUATERNION: 10.0, LOCAL_POSITION_NED: 30.0, GLOBAL_POSITION_INT: 5.0,
    VFR_HUD: 4.0, ALTITUDE: 1.0, BATTERY_STATUS: 0.5, HOME_POSITION: 0.5,
    EXTENDED_SYS_STATE: 1.0,
}

# SYS_STATUS sensor bits reported present + enabled + healthy (MAVSDK health_all_ok/armable)
SENSOR_BITS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
#: PX4 v1.15.0 official, packed as PX4 does (major<<24 | minor<<16 | patch<<8 | type).
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255

# commands
CMD_NAV_RTL, CMD_NAV_LAND, CMD_NAV_TAKEOFF = 20, 21, 22
CMD_DO_SET_MODE, CMD_ARM_DISARM, CMD_GET_HOME = 176, 400, 410
CMD_GET_MSG_INTERVAL, CMD_SET_MSG_INTERVAL, CMD_REQUEST_MESSAGE = 510, 511, 512
CMD_REQUEST_CAPABILITIES = 520

#: Command rate limit per link (token bucket, wall time): refill per s and burst size.
CMD_RATE_PER_S = 200.0
CMD_BURST = 100.0
#: Max physics catch-up per loop iteration (simulated s) before time slips.
MAX_CATCHUP_S = 2.0


@dataclass
class LinkSpec:
    """One MAVLink UDP link: where it listens and where it sends first; 'api' or 'gcs' rates."""

    listen_host: str
    listen_port: int
    out_host: str
    out_port: int
    kind: str = "gcs"


@dataclass
class MockConfig:
    """Everything the server needs (built by ``cli.py``)."""

    links: list[LinkSpec]
    sysid: int = 1
    speed: float = 1.0
    model: QuadModel = field(default_factory=QuadModel)
    takeoff_alt: float | None = None
    takeoff_speed: float | None = None
    land_speed: float | None = None
    signing_key: bytes | None = None
    log_dir: Path | None = None
    loss: float = 0.0
    latency_ms: float = 0.0
    wind_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust: float = 0.0
    mismatch: float = 0.0
    noise: float = 0.0
    seed: int | None = None
    home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
    heading_deg: float = 90.0  # initial compass heading (NED yaw, deg); 90 = east = ENU yaw 0
    physics_hz: float = 250.0
    state_log_hz: float = 50.0
    params: dict[str, float] = field(default_factory=dict)
    #: ``--plant``: velocity-loop plant parameters (sitl_mock.plant); None = the model
    plant: PlantParams | None = None


class _Capture:
    """File-like sink for pymavlink's ``*_send`` helpers: keeps the last frame."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.frames.append(bytes(buf))


class Link:
    """Runtime state of one link."""

    def __init__(self, index: int, spec: LinkSpec, sysid: int) -> None:
        self.index = index
        self.spec = spec
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((spec.listen_host, spec.listen_port))
        self.sock.setblocking(False)
        self.local_port = self.sock.getsockname()[1]
        self.target: tuple[str, int] = (spec.out_host, spec.out_port)
        self.capture = _Capture()
        self.mav = mavlink.MAVLink(self.capture, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        defaults = DEFAULT_RATES_API if spec.kind == "api" else DEFAULT_RATES_GCS
        self.default_intervals = {k: 1.0 / v for k, v in defaults.items()}
        self.intervals: dict[int, float] = dict(self.default_intervals)
        self.next_due: dict[int, float] = {k: 0.0 for k in self.intervals}
        self.tokens = CMD_BURST
        self.token_time = time.monotonic()

    def reset_parser(self) -> None:
        """Forget partial frames (each UDP datagram is parsed on its own)."""
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    def take_token(self) -> bool:
        now = time.monotonic()
        self.tokens = min(CMD_BURST, self.tokens + (now - self.token_time) * CMD_RATE_PER_S)
        self.token_time = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


def _s(value: Any) -> str:
    """pymavlink char[] field -> str."""
    if isinstance(value, bytes | bytearray):
        return value.split(b"\0", 1)[0].decode("utf-8", "replace")
    return str(value).split("\0", 1)[0]


class MockServer:
    """The vehicle process: owns the vehicle, the links, the log; :meth:`run` is the loop."""

    def __init__(self, cfg: MockConfig) -> None:
        if cfg.speed <= 0 or not math.isfinite(cfg.speed):
            raise ValueError(f"speed must be > 0, got {cfg.speed}")
        self.cfg = cfg
        self.sysid = cfg.sysid
        self.speed = float(cfg.speed)
        self.params = ParamStore()
        self.params.set("MAV_SYS_ID", cfg.sysid)
        plant = V.PlantOptions(
            wind_enu=np.array(cfg.wind_enu, float),
            gust_sigma=float(cfg.gust),
            mismatch=float(cfg.mismatch),
            seed=cfg.seed,
            loop=cfg.plant,
        )
        self.vehicle = V.Vehicle(cfg.model, self.params, plant, physics_hz=cfg.physics_hz)
        self.vehicle.x[3] = frames.yaw_ned_to_enu(math.radians(cfg.heading_deg))
        self.vehicle.hold_yaw = float(self.vehicle.x[3])
        for name, value in (
            ("MIS_TAKEOFF_ALT", cfg.takeoff_alt),
            ("MPC_TKO_SPEED", cfg.takeoff_speed),
            ("MPC_LAND_SPEED", cfg.land_speed),
        ):
            if value is not None:
                self.params.set(name, value)
        for name, value in cfg.params.items():
            self.params.set(name, value)
        self.rng = np.random.default_rng(cfg.seed)  # telemetry noise + link loss
        self.links = [Link(i, spec, cfg.sysid) for i, spec in enumerate(cfg.links)]
        if cfg.signing_key is not None:
            for link in self.links:
                s = link.mav.signing
                s.secret_key = cfg.signing_key
                s.sign_outgoing = True
                s.allow_unsigned_callback = allow_unsigned
                s.link_id = link.index
                s.timestamp = signing_timestamp_now()
        self.epoch_start = time.time()
        self.log = FlightLog(cfg.log_dir, self.epoch_start) if cfg.log_dir else None
        self.stats: dict[str, int] = {}
        self.tx_count = 0
        self.rx_count = 0
        self.delayed: list[tuple[float, int, str, int, Any]] = []
        self._delay_seq = 0
        self.stopping = False
        self.wall0 = time.monotonic()
        self.next_state_log = 0.0
        self._next_flush = 0.0
        self._last_notice: dict[str, float] = {}
        self._errors_printed = 0
        self.time_slips = 0

    # ------------------------------------------------------------------ time
    def sim_now(self) -> float:
        """Target simulated time (s) for the current wall clock."""
        return (time.monotonic() - self.wall0) * self.speed

    def time_boot_ms(self) -> int:
        return int(self.vehicle.t * 1000.0) & 0xFFFFFFFF

    def time_usec(self) -> int:
        return int(self.vehicle.t * 1e6)

    def sync_physics(self) -> None:
        """Integrate the plant up to the current simulated time (fixed steps)."""
        v = self.vehicle
        target = self.sim_now()
        if target - v.t > MAX_CATCHUP_S:
            # fell behind (suspended / overloaded): slip the clock instead of spiralling
            self.time_slips += 1
            self.wall0 += (target - v.t - MAX_CATCHUP_S) / self.speed
            target = v.t + MAX_CATCHUP_S
        dt = v.physics_dt
        log_period = 1.0 / self.cfg.state_log_hz
        while v.t + dt <= target + 1e-12:
            v.step(dt)
            if self.log is not None and v.t >= self.next_state_log:
                self._log_state()
                self.next_state_log += log_period
                if self.next_state_log < v.t:
                    self.next_state_log = v.t + log_period

    def _log_state(self) -> None:
        v = self.vehicle
        assert self.log is not None
        self.log.state(
            [f"{v.t:.4f}"] + [f"{a:.5f}" for a in v.x] + [f"{a:.5f}" for a in v.u_cmd]
            + [V.mode_name(v.mode), int(v.armed), v.landed_state()]
        )

    # ------------------------------------------------------------------ stats
    def count(self, key: str, n: int = 1) -> None:
        self.stats[key] = self.stats.get(key, 0) + n

    def notice(self, key: str, severity: int, text: str, every_s: float = 5.0) -> None:
        """STATUSTEXT, at most once per ``every_s`` simulated s per key."""
        last = self._last_notice.get(key, -1e9)
        if self.vehicle.t - last >= every_s:
            self._last_notice[key] = self.vehicle.t
            self.vehicle.say(severity, text)

    def summary(self) -> dict[str, Any]:
        v = self.vehicle
        c = v.counters
        rejected = {k: n for k, n in sorted(self.stats.items()) if not k.startswith("ignored_")}
        ignored = {k[len("ignored_"):]: n for k, n in sorted(self.stats.items())
                   if k.startswith("ignored_")}
        sig = {k[len("signing_"):]: n for k, n in self.stats.items() if k.startswith("signing_")}
        cpu = os.times()
        return {
            "sim_time_s": round(v.t, 4),
            "wall_time_s": round(time.monotonic() - self.wall0, 3),
            "speed": self.speed,
            "sysid": self.sysid,
            "cpu_user_s": cpu.user,
            "cpu_system_s": cpu.system,
            "rx_messages": self.rx_count,
            "tx_messages": self.tx_count,
            "rejected": rejected,
            "ignored_messages": ignored,
            "signing_rejections": sig,
            "setpoints_accepted": c.setpoints_accepted,
            "setpoints_rejected": dict(c.setpoints_rejected),
            "umax": {
                "limit": v.u_max.tolist(),
                "violations": c.umax_violations,
                "violations_per_axis": {
                    ax: n for ax, n in zip(("fwd", "left", "up", "yaw"),
                                           c.umax_violations_axis, strict=True)
                },
                "worst_excess": c.umax_worst_excess,
            },
            "failsafes": list(c.failsafes),
            "mode_changes": c.mode_changes,
            "arms": c.arms,
            "disarms": c.disarms,
            "time_slips": self.time_slips,
            "final": {
                "mode": V.mode_name(v.mode),
                "armed": v.armed,
                "state_enu_flu": [round(float(a), 5) for a in v.x],
            },
        }

    # ------------------------------------------------------------------ sending
    def _emit(self, link: Link, msg: Any) -> None:
        """Pack ``msg`` for ``link`` and send it (subject to --loss / --latency-ms)."""
        try:
            buf = msg.pack(link.mav)
        except Exception as exc:  # a bug in a builder must not kill the loop
            self._report_error(f"pack {msg.get_type()}: {exc}")
            return
        link.mav.seq = (link.mav.seq + 1) % 256
        if self.log is not None:
            self.log.frame(self.vehicle.t, buf)
        if self.cfg.loss > 0 and self.rng.random() < self.cfg.loss:
            self.count("dropped_out_loss")
            return
        if self.cfg.latency_ms > 0:
            self._delay("out", link.index, buf)
            return
        self._sendto(link, buf)

    def _sendto(self, link: Link, buf: bytes) -> None:
        try:
            link.sock.sendto(buf, link.target)
            self.tx_count += 1
        except OSError:
            self.count("send_errors")

    def _delay(self, kind: str, link_index: int, payload: Any) -> None:
        release = time.monotonic() + self.cfg.latency_ms / 1000.0 / self.speed
        self._delay_seq += 1
        heapq.heappush(self.delayed, (release, self._delay_seq, kind, link_index, payload))

    def send_statustexts(self) -> None:
        ev = self.vehicle.events
        while ev:
            severity, text = ev.popleft()
            for link in self.links:
                self._emit(link, link.mav.statustext_encode(severity, text.encode()[:50]))

    # ------------------------------------------------------------------ telemetry builders
    def _measured_ned(self) -> tuple[np.ndarray, np.ndarray, float, float]:
        pos, vel, yaw, yawrate = frames.state_to_ned(self.vehicle.x)
        if self.cfg.noise > 0:
            pos = pos + self.rng.normal(0.0, self.cfg.noise, 3)
            vel = vel + self.rng.normal(0.0, self.cfg.noise, 3)
        return pos, vel, yaw, yawrate

    def _attitude(self) -> tuple[float, float, float, float]:
        """(roll, pitch, yaw NED rad, yawspeed NED rad/s); tilt from body acceleration."""
        g = 9.81
        a_fwd, a_right, _, _ = frames.body_flu_to_frd(self.vehicle.v_dot)
        pitch = -math.atan2(float(a_fwd), g)  # nose down to accelerate forward
        roll = math.atan2(float(a_right), g)  # right wing down to accelerate right
        _, _, yaw_ned, yawrate_ned = frames.state_to_ned(self.vehicle.x)
        return roll, pitch, yaw_ned, yawrate_ned

    def _global(self, pos_ned: np.ndarray) -> tuple[int, int, float]:
        lat0, lon0, alt0 = self.cfg.home
        lat = lat0 + math.degrees(pos_ned[0] / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(pos_ned[1] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), alt0 - float(pos_ned[2])

    def build(self, mav: mavlink.MAVLink, msg_id: int) -> Any | None:
        """The message ``msg_id`` for the current state, or None if the mock has no such."""
        v = self.vehicle
        if msg_id == HEARTBEAT:
            main, sub = v.mode
            base = 0x1D | (0x80 if v.armed else 0)
            return mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                (main << 16) | (sub << 24),
                mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY, 3,
            )
        if msg_id == SYS_STATUS:
            volt, cur, rem = self._battery()
            return mav.sys_status_encode(
                SENSOR_BITS, SENSOR_BITS, SENSOR_BITS, 150, int(volt * 1000), int(cur * 100),
                rem, 0, 0, 0, 0, 0, 0,
            )
        if msg_id == SYSTEM_TIME:
            return mav.system_time_encode(
                int((self.epoch_start + v.t) * 1e6), self.time_boot_ms()
            )
        if msg_id == LOCAL_POSITION_NED:
            pos, vel, _, _ = self._measured_ned()
            return mav.local_position_ned_encode(
                self.time_boot_ms(), *[float(a) for a in pos], *[float(a) for a in vel]
            )
        if msg_id == ATTITUDE:
            roll, pitch, yaw, yawspeed = self._attitude()
            return mav.attitude_encode(self.time_boot_ms(), roll, pitch, yaw, 0.0, 0.0, yawspeed)
        if msg_id == ATTITUDE_QUATERNION:
            roll, pitch, yaw, yawspeed = self._attitude()
            q = _quaternion(roll, pitch, yaw)
            return mav.attitude_quaternion_encode(
                self.time_boot_ms(), *q, 0.0, 0.0, yawspeed, [0.0, 0.0, 0.0, 0.0]
            )
        if msg_id == GLOBAL_POSITION_INT:
            pos, vel, yaw, _ = self._measured_ned()
            lat, lon, alt = self._global(pos)
            hdg = int(round(math.degrees(yaw) * 100)) % 36000
            return mav.global_position_int_encode(
                self.time_boot_ms(), lat, lon, int(alt * 1000), int(-pos[2] * 1000),
                int(vel[0] * 100), int(vel[1] * 100), int(vel[2] * 100), hdg,
            )
        if msg_id == GPS_RAW_INT:
            pos, vel, yaw, _ = self._measured_ned()
            lat, lon, alt = self._global(pos)
            gs = math.hypot(vel[0], vel[1])
            cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) * 100)) % 36000
            return mav.gps_raw_int_encode(
                self.time_usec(), 3, lat, lon, int(alt * 1000), 80, 120, int(gs * 100), cog, 12,
            )
        if msg_id == VFR_HUD:
            pos, vel, yaw, _ = self._measured_ned()
            gs = math.hypot(vel[0], vel[1])
            alt = self.cfg.home[2] - float(pos[2])
            thr = 50 if v.armed and not v.on_ground else 0
            return mav.vfr_hud_encode(
                gs, gs, int(math.degrees(yaw)) % 360, thr, alt, -float(vel[2])
            )
        if msg_id == ALTITUDE:
            pos, _, _, _ = self._measured_ned()
            up = -float(pos[2])
            amsl = self.cfg.home[2] + up
            return mav.altitude_encode(
                self.time_usec(), amsl, amsl, up, up, float("nan"), up
            )
        if msg_id == BATTERY_STATUS:
            volt, cur, rem = self._battery()
            cell = int(volt / 4 * 1000)
            voltages = [cell] * 4 + [65535] * 6
            used_mah = int((1.0 - v.battery_remaining) * 5000)
            return mav.battery_status_encode(
                0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
                voltages, int(cur * 100), used_mah, -1, rem,
            )
        if msg_id == HOME_POSITION:
            lat0, lon0, alt0 = self.cfg.home
            return mav.home_position_encode(
                int(round(lat0 * 1e7)), int(round(lon0 * 1e7)), int(alt0 * 1000),
                0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.time_usec(),
            )
        if msg_id == EXTENDED_SYS_STATE:
            return mav.extended_sys_state_encode(0, v.landed_state())
        if msg_id == AUTOPILOT_VERSION:
            uid2 = [0] * 18
            return mav.autopilot_version_encode(
                CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                0x26AC, 0x0011, 0x4D4F434B00000000 + self.sysid, uid2,
            )
        return None

    def _battery(self) -> tuple[float, float, int]:
        v = self.vehicle
        volt = 14.0 + 2.8 * v.battery_remaining
        cur = (8.0 if not v.on_ground else 1.5) if v.armed else 0.3
        return volt, cur, int(round(v.battery_remaining * 100))

    def send_due_telemetry(self) -> None:
        t = self.vehicle.t
        for link in self.links:
            for msg_id, due in link.next_due.items():
                if due <= t + 1e-9:
                    interval = link.intervals.get(msg_id, 0.0)
                    if interval <= 0:
                        continue
                    msg = self.build(link.mav, msg_id)
                    if msg is not None:
                        self._emit(link, msg)
                    nxt = due + interval
                    link.next_due[msg_id] = nxt if nxt > t else t + interval

    def next_wakeup_wall(self) -> float:
        """Wall seconds until the next scheduled message (capped for housekeeping)."""
        t = self.vehicle.t
        soonest = 0.1 * self.speed
        for link in self.links:
            for msg_id, due in link.next_due.items():
                if link.intervals.get(msg_id, 0.0) > 0:
                    soonest = min(soonest, due - t)
        wait = max(soonest, 0.0) / self.speed
        if self.delayed:
            wait = min(wait, max(self.delayed[0][0] - time.monotonic(), 0.0))
        return min(wait, 0.1)

    # ------------------------------------------------------------------ receiving
    def on_datagram(self, link: Link, data: bytes, addr: tuple[str, int]) -> None:
        """A UDP datagram arrived on ``link`` (applies --loss and --latency-ms)."""
        if self.cfg.loss > 0 and self.rng.random() < self.cfg.loss:
            self.count("dropped_in_loss")
            return
        if self.cfg.latency_ms > 0:
            self._delay("in", link.index, (data, addr))
            return
        self.process_datagram(link, data, addr)

    def process_datagram(self, link: Link, data: bytes, addr: tuple[str, int]) -> None:
        self.sync_physics()
        link.reset_parser()
        try:
            msgs = link.mav.parse_buffer(data) or []
        except Exception:  # robust_parsing should prevent this; never crash on input
            self.count("parse_errors")
            msgs = []
        if link.mav.buf_len() > 0:
            self.count("truncated_frames")
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data):
                self._classify_bad(m)
                continue
            if isinstance(m, mavlink.MAVLink_unknown):
                self.count("unknown_msgid")
                continue
            self.rx_count += 1
            link.target = addr
            if self.log is not None:
                self.log.frame(self.vehicle.t, m.get_msgbuf())
            try:
                self.dispatch(link, m)
            except Exception as exc:
                self.count("handler_errors")
                self._report_error(f"handling {m.get_type()}: {exc}\n{traceback.format_exc()}")
        self.send_statustexts()

    def _classify_bad(self, m: Any) -> None:
        reason = str(getattr(m, "reason", ""))
        data = bytes(getattr(m, "data", b""))
        if "signature" in reason.lower():
            signed = len(data) > 2 and data[0] == 0xFD and bool(data[2] & 0x01)
            key = "signing_bad_signature" if signed else "signing_unsigned"
            self.count(key)
            what = "badly signed" if signed else "unsigned"
            self.notice(key, V.SEV_WARNING, f"Signing: rejected {what} message(s)")
        elif "crc" in reason.lower():
            self.count("bad_crc")
        elif "prefix" in reason.lower():
            self.count("bad_prefix")
        elif "length" in reason.lower():
            self.count("bad_length")
        elif "incompat" in reason.lower():
            self.count("bad_incompat_flags")
        else:
            self.count("bad_other")

    def _report_error(self, text: str) -> None:
        if self._errors_printed < 20:
            self._errors_printed += 1
            print(f"sitl-mock: internal error {text}", file=sys.stderr, flush=True)

    def _for_us(self, m: Any) -> bool:
        ts = int(getattr(m, "target_system", 0))
        tc = int(getattr(m, "target_component", 0))
        if ts not in (0, self.sysid) or tc not in (0, 1):
            self.count("other_target")
            return False
        return True

    def dispatch(self, link: Link, m: Any) -> None:
        """Act on one valid message."""
        mtype = m.get_type()
        if m.get_srcSystem() == self.sysid and m.get_srcComponent() == 1:
            self.count("own_echo")
            return
        if mtype == "HEARTBEAT":
            if m.type == mavlink.MAV_TYPE_GCS:
                self.vehicle.gcs_heartbeat()
            return
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._for_us(m):
                return
            if not link.take_token():
                self.count("command_flood")
                self.notice("flood", V.SEV_WARNING, "Command flood: dropping commands")
                return
            self.handle_command(link, m)
            return
        if mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_us(m):
                self.handle_setpoint(link, m)
            return
        if mtype == "PARAM_REQUEST_LIST":
            if self._for_us(m):
                for i in range(len(self.params)):
                    self._emit(link, self._param_value(link.mav, i))
            return
        if mtype == "PARAM_REQUEST_READ":
            if self._for_us(m):
                self.handle_param_read(link, m)
            return
        if mtype == "PARAM_SET":
            if self._for_us(m):
                self.handle_param_set(link, m)
            return
        if mtype == "SET_MODE":
            if int(m.target_system) == self.sysid and int(m.base_mode) & 1:
                main = (int(m.custom_mode) >> 16) & 0xFF
                sub = (int(m.custom_mode) >> 24) & 0xFF
                self.vehicle.set_mode(main, sub)
            return
        if mtype == "TIMESYNC":
            if int(m.tc1) == 0:
                self._emit(link, link.mav.timesync_encode(int(self.vehicle.t * 1e9), int(m.ts1)))
            return
        if mtype == "MISSION_REQUEST_LIST":
            if self._for_us(m):
                self._emit(link, link.mav.mission_count_encode(
                    m.get_srcSystem(), m.get_srcComponent(), 0,
                    int(getattr(m, "mission_type", 0))))
            return
        self.count(f"ignored_{mtype.lower()}")

    # ------------------------------------------------------------------ handlers
    def handle_setpoint(self, link: Link, m: Any) -> None:
        v = self.vehicle
        sp, _reason = v.offer_setpoint(
            int(m.coordinate_frame), int(m.type_mask), (m.x, m.y, m.z), (m.vx, m.vy, m.vz),
            float(m.yaw), float(m.yaw_rate),
        )
        if sp is None:
            self.count("setpoint_rejected")
            return
        if self.log is not None:
            self.log.setpoint(
                [f"{v.t:.4f}", link.index, int(m.coordinate_frame), int(m.type_mask)]
                + [f"{float(a):.5f}" for a in (m.x, m.y, m.z, m.vx, m.vy, m.vz, m.yaw, m.yaw_rate)]
                + [f"{a:.5f}" for a in sp.u_flu]
                + [int(sp.clamped), V.mode_name(v.mode)]
            )

    def _ack(self, link: Link, m: Any, command: int, result: int, param2: int = 0) -> None:
        self._emit(link, link.mav.command_ack_encode(
            command, result, 0, param2, m.get_srcSystem(), m.get_srcComponent()
        ))

    def handle_command(self, link: Link, m: Any) -> None:
        v = self.vehicle
        cmd = int(m.command)
        p = [float(m.param1), float(m.param2), float(m.param3), float(m.param4)]
        if m.get_type() == "COMMAND_INT":
            p += [float(m.x), float(m.y), float(m.z)]
        else:
            p += [float(m.param5), float(m.param6), float(m.param7)]
        reason = ""
        follow: list[int] = []
        result = V.UNSUPPORTED
        if cmd == CMD_ARM_DISARM:
            force = int(round(p[1])) == V.FORCE_MAGIC if math.isfinite(p[1]) else False
            if p[0] >= 0.5:
                result, reason = v.arm(force)
            else:
                result, reason = v.disarm(force)
        elif cmd == CMD_NAV_TAKEOFF:
            # param7 / z: altitude AMSL (m), like PX4; COMMAND_INT in a *_RELATIVE_ALT frame
            # (3, 6) gives it above home. NaN or too low: MIS_TAKEOFF_ALT.
            rel = None
            relative = m.get_type() == "COMMAND_INT" and int(m.frame) in (3, 6)
            if math.isfinite(p[6]):
                rel = p[6] if relative else p[6] - self.cfg.home[2]
                if rel <= 0.1:
                    rel = None
            result, reason = v.takeoff(rel)
        elif cmd == CMD_NAV_LAND:
            result, reason = v.land()
        elif cmd == CMD_NAV_RTL:
            result, reason = v.rtl()
        elif cmd == CMD_DO_SET_MODE:
            if not (math.isfinite(p[0]) and int(p[0]) & 1):
                result, reason = V.UNSUPPORTED, "DO_SET_MODE: only custom (PX4) modes supported"
            elif not (math.isfinite(p[1]) and math.isfinite(p[2])):
                result, reason = V.DENIED, "DO_SET_MODE: main/sub mode not finite"
            else:
                result, reason, _changed = v.set_mode(int(p[1]), int(p[2]))
                quirk = int(self.params["MOCK_ACK_QUIRK"]) == 1
                if (result == V.DENIED and int(p[1]) == V.MAIN_OFFBOARD and quirk):
                    result = V.ACCEPTED  # PX4: ACKed 0, commander refuses, mode unchanged
        elif cmd == CMD_SET_MSG_INTERVAL:
            result, reason = self._set_interval(link, p[0], p[1])
        elif cmd == CMD_GET_MSG_INTERVAL:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            if self.build(link.mav, msg_id) is None and msg_id != AUTOPILOT_VERSION:
                result = V.DENIED
            else:
                result = V.ACCEPTED
                iv = link.intervals.get(msg_id, 0.0)
                self._ack(link, m, cmd, result)
                self._emit(link, link.mav.message_interval_encode(
                    msg_id, int(iv * 1e6) if iv > 0 else -1))
                return
        elif cmd in (CMD_REQUEST_MESSAGE, CMD_REQUEST_CAPABILITIES, CMD_GET_HOME):
            msg_id = {CMD_REQUEST_CAPABILITIES: AUTOPILOT_VERSION, CMD_GET_HOME: HOME_POSITION}.get(
                cmd, int(p[0]) if math.isfinite(p[0]) else -1
            )
            if 0 <= msg_id < 1 << 24 and self.build(link.mav, msg_id) is not None:
                result = V.ACCEPTED
                follow.append(msg_id)
            else:
                result = V.UNSUPPORTED
        else:
            self.count("unsupported_command")
        self._ack(link, m, cmd, result)
        if reason:
            v.say(V.SEV_CRITICAL if result != V.ACCEPTED else V.SEV_WARNING, reason)
        for msg_id in follow:
            msg = self.build(link.mav, msg_id)
            if msg is not None:
                self._emit(link, msg)

    def _set_interval(self, link: Link, msg_id_f: float, interval_us: float) -> tuple[int, str]:
        if not (math.isfinite(msg_id_f) and math.isfinite(interval_us)):
            return V.DENIED, "SET_MESSAGE_INTERVAL: non-finite parameters"
        msg_id = int(msg_id_f)
        if msg_id == AUTOPILOT_VERSION or self.build(link.mav, msg_id) is None:
            return V.DENIED, f"SET_MESSAGE_INTERVAL: message {msg_id} not streamable"
        if interval_us < 0:
            link.intervals[msg_id] = 0.0
        elif interval_us == 0:
            link.intervals[msg_id] = link.default_intervals.get(msg_id, 0.0)
        else:
            link.intervals[msg_id] = max(interval_us * 1e-6, 1e-3)
        link.next_due[msg_id] = self.vehicle.t
        return V.ACCEPTED, ""

    def _param_value(self, mav: mavlink.MAVLink, index: int) -> Any:
        d = self.params.definition(index)
        value, ptype = encode_wire(d, self.params[d.name])
        return mav.param_value_encode(d.name.encode(), value, ptype, len(self.params), index)

    def handle_param_read(self, link: Link, m: Any) -> None:
        idx = int(m.param_index)
        try:
            if idx < 0:
                idx = self.params.index_of(self.params.definition(_s(m.param_id)).name)
            self._emit(link, self._param_value(link.mav, idx))
        except (ParamError, KeyError) as exc:
            self.count("param_unknown")
            self.notice(f"param:{_s(m.param_id)}", V.SEV_WARNING, f"Param read: {exc}", 1.0)

    def handle_param_set(self, link: Link, m: Any) -> None:
        name = _s(m.param_id)
        try:
            d = self.params.definition(name)
        except ParamError as exc:
            self.count("param_unknown")
            self.notice(f"param:{name}", V.SEV_WARNING, f"Param set: {exc}", 1.0)
            return
        try:
            self.params.set(name, decode_wire(d, float(m.param_value), int(m.param_type)))
        except ParamError as exc:
            self.count("param_rejected")
            self.vehicle.say(V.SEV_WARNING, f"Param set: {exc}")
        self._emit(link, self._param_value(link.mav, self.params.index_of(name)))

    # ------------------------------------------------------------------ loop
    def _release_delayed(self) -> None:
        now = time.monotonic()
        while self.delayed and self.delayed[0][0] <= now:
            _, _, kind, li, payload = heapq.heappop(self.delayed)
            link = self.links[li]
            if kind == "out":
                self._sendto(link, payload)
            else:
                self.process_datagram(link, *payload)

    def _housekeeping(self) -> None:
        now = time.monotonic()
        if now >= self._next_flush:
            self._next_flush = now + 1.0
            if self.log is not None:
                self.log.flush()
                self.log.write_summary(self.summary())
        if self.cfg.signing_key is not None:
            ts = signing_timestamp_now()
            for link in self.links:
                if link.mav.signing.timestamp < ts:
                    link.mav.signing.timestamp = ts

    def request_stop(self, *_args: Any) -> None:
        self.stopping = True

    def run(self, duration_s: float | None = None) -> None:
        """Serve until SIGTERM/SIGINT (or ``duration_s`` wall seconds)."""
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        socks = {link.sock: link for link in self.links}
        self.wall0 = time.monotonic()
        t_end = None if duration_s is None else self.wall0 + duration_s
        try:
            while not self.stopping:
                self.sync_physics()
                self._release_delayed()
                self.send_statustexts()
                self.send_due_telemetry()
                self._housekeeping()
                if t_end is not None and time.monotonic() >= t_end:
                    break
                try:
                    ready, _, _ = select.select(list(socks), [], [], self.next_wakeup_wall())
                except InterruptedError:
                    continue
                for sock in ready:
                    link = socks[sock]
                    for _ in range(256):
                        try:
                            data, addr = sock.recvfrom(65535)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError:
                            self.count("recv_errors")
                            break
                        self.on_datagram(link, data, addr)
        finally:
            self.close()

    def close(self) -> None:
        if self.log is not None and not self.log.closed:
            self.log.write_summary(self.summary())
            self.log.close()
        for link in self.links:
            with contextlib.suppress(OSError):
                link.sock.close()


def _quaternion(roll: float, pitch: float, yaw: float) -> list[float]:
    """ZYX Euler (rad, NED/FRD) -> quaternion [w, x, y, z]."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
