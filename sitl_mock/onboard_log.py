"""The mock's onboard flight log, as its autopilot writes one, and the MAVLink log protocol
that serves it.

Recording (:class:`OnboardLogs`, a step hook of the vehicle): a log starts when the vehicle
arms and is complete when it disarms (PX4 SDLOG_MODE 0, ArduPilot LOG_DISARMED 0). It
samples the plant's true state (the estimator's output of a real vehicle; the telemetry's
noise is not in it, and no random number is drawn, so lockstep stays deterministic) at the
rate the real autopilot's SITL logs it (:data:`SAMPLE_HZ`, :data:`SAMPLE_HZ_ARDUPILOT`) and
the setpoints as the real logger keeps them: ArduPilot every accepted one (GUIP), PX4 at its
logger's intervals (:data:`PX4_SETPOINT_INTERVAL_S`, :data:`PX4_LPS_INTERVAL_S`):

- PX4 dialect, a ULog (:class:`~sitl_mock.log_formats.ULogWriter`): topics
  ``vehicle_local_position`` (NED m, m/s, heading rad), ``vehicle_attitude`` (q FRD->NED),
  ``vehicle_angular_velocity`` (body FRD rad/s), ``trajectory_setpoint`` (the setpoint as
  PX4 publishes it: world NED velocity, yawspeed rad/s), ``vehicle_local_position_setpoint``
  (the velocity setpoint flown), ``vehicle_status`` (nav_state,
  arming_state, vehicle_type) and ``vehicle_land_detected``; every parameter at arming.
- ArduPilot dialect, a DataFlash .bin (:class:`~sitl_mock.log_formats.DataFlashWriter`):
  ``XKF1`` (EKF attitude deg, velocity NED m/s, position NED m), ``RATE`` (desired and
  measured yaw rate deg/s), ``ATT`` (the heading target DesYaw deg: the yaw-rate command
  integrated), ``GUIP`` (the guided target: velocity NEU m/s), ``MODE``,
  ``ARM``, ``MSG`` and ``PARM``.

Finished logs are kept in memory (and written to ``<log dir>/onboard/`` when the mock has a log
directory); with a log directory only the last :data:`LOGS_IN_MEMORY` keep their bytes in
memory, older ones are read back from their files when requested. Serving
(:meth:`OnboardLogs.handle`): LOG_REQUEST_LIST -> one LOG_ENTRY per log (one with ``num_logs``
0 when there is none); LOG_REQUEST_DATA -> LOG_DATA of 90 bytes from ``ofs``, at most
:data:`MAX_BURST` of them per request (a real autopilot streams the whole ``count``; a client
re-requests what it lacks either way), a LOG_DATA with count 0 at the end of the log;
LOG_REQUEST_END stops nothing (nothing streams on); LOG_ERASE drops all.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from controller import frames
from mavcommon.guarded_file import write_atomic

from .log_formats import DataFlashWriter, ULogWriter

if TYPE_CHECKING:
    from .links import Link
    from .server import MockServer
    from .vehicle import Vehicle

#: state topics' sampling rate (vehicle Hz): PX4 SITL logs vehicle_local_position and
#: vehicle_attitude at full rate (125-217 Hz measured), ArduCopter XKF1, RATE and ATT at 10 Hz
#: (default LOG_BITMASK; both measured on SITL, docs/sitl.md)
SAMPLE_HZ = 50.0
SAMPLE_HZ_ARDUPILOT = 10.0
#: PX4's logger intervals (logged_topics.cpp, s): trajectory_setpoint 200 ms and
#: vehicle_local_position_setpoint 100 ms, whatever rate the setpoints arrive at; each logged
#: sample is the latest message, with the time it was published
PX4_SETPOINT_INTERVAL_S = 0.2
PX4_LPS_INTERVAL_S = 0.1
#: LOG_DATA messages answered per LOG_REQUEST_DATA
MAX_BURST = 64
#: finished logs whose bytes stay in memory; older ones written to the log directory are read
#: back from it when requested (hours of flights on one mock, ``gcs soak``, keep its memory
#: flat, as a real autopilot's logs are on its SD card)
LOGS_IN_MEMORY = 4
#: LOG_DATA payload (bytes)
CHUNK = 90
#: PX4 vehicle_status.nav_state per mode name; vehicle_type 1 = rotary wing
PX4_NAV_STATE = {"MANUAL": 0, "ALTCTL": 1, "POSCTL": 2, "AUTO.MISSION": 3, "AUTO.LOITER": 4,
                 "AUTO.RTL": 5, "OFFBOARD": 14, "AUTO.TAKEOFF": 17, "AUTO.LAND": 18}
ULOG_TOPICS: dict[str, list[tuple[str, str]]] = {
    "vehicle_local_position": [("uint64_t", "timestamp"), ("float", "x"), ("float", "y"),
                               ("float", "z"), ("float", "vx"), ("float", "vy"),
                               ("float", "vz"), ("float", "heading"), ("bool", "xy_valid"),
                               ("bool", "z_valid"), ("bool", "v_xy_valid"),
                               ("bool", "v_z_valid")],
    "vehicle_attitude": [("uint64_t", "timestamp"), ("float[4]", "q")],
    "vehicle_angular_velocity": [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"),
                                 ("float[3]", "xyz")],
    "trajectory_setpoint": [("uint64_t", "timestamp"), ("float[3]", "position"),
                            ("float[3]", "velocity"), ("float[3]", "acceleration"),
                            ("float[3]", "jerk"), ("float", "yaw"), ("float", "yawspeed")],
    "vehicle_local_position_setpoint": [("uint64_t", "timestamp"), ("float", "x"),
                                        ("float", "y"), ("float", "z"), ("float", "vx"),
                                        ("float", "vy"), ("float", "vz"),
                                        ("float[3]", "acceleration"), ("float[3]", "thrust"),
                                        ("float", "yaw"), ("float", "yawspeed")],
    "vehicle_status": [("uint64_t", "timestamp"), ("uint8_t", "nav_state"),
                       ("uint8_t", "arming_state"), ("uint8_t", "vehicle_type"),
                       ("bool", "is_vtol")],
    "vehicle_land_detected": [("uint64_t", "timestamp"), ("bool", "landed")],
}
DF_MESSAGES = (
    ("PARM", "QNf", "TimeUS,Name,Value"),
    ("MSG", "QZ", "TimeUS,Message"),
    ("MODE", "QMBB", "TimeUS,Mode,ModeNum,Rsn"),
    ("ARM", "QBIBB", "TimeUS,ArmState,ArmChecks,Forced,Method"),
    ("XKF1", "QBccCfffffffccce", "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ,OH"),
    ("RATE", "Qfffffffffffff",
     "TimeUS,RDes,R,ROut,PDes,P,POut,YDes,Y,YOut,ADes,A,AOut,AOutSlew"),
    ("ATT", "QffffffB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,AEKF"),
    ("GUIP", "QBfffbffffff", "TimeUS,Type,pX,pY,pZ,Terrain,vX,vY,vZ,aX,aY,aZ"),
)


@dataclass
class LogEntry:
    """A finished log: its id (PX4 from 0, ArduPilot from 1), UTC start (s), size (bytes),
    its bytes (None once dropped from memory: then read from ``path``), the file written."""

    log_id: int
    time_utc: int
    data: bytes | None
    suffix: str
    size: int = 0
    path: Path | None = None


def _euler_to_quat(roll: float, pitch: float, yaw: float) -> list[float]:
    """(w, x, y, z) of the ZYX Euler angles (rad)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


class _Recording:
    """One log being written (arming to disarming)."""

    def __init__(self, px4: bool, t_s: float, params: Any, mode: str) -> None:
        self.px4 = px4
        self.next_sample = t_s
        self.mode = ""
        self.sp_t: float | None = None
        self.yaw_cmd = 0.0  # the current setpoint's yaw rate, NED rad/s
        self.des_yaw: float | None = None  # ATT.DesYaw: the heading target, NED rad
        self.des_t = 0.0  # vehicle s of its last update
        self.vel_sp = False  # the current setpoint is a velocity one
        self.v_ned_sp: list[float] = [0.0, 0.0, 0.0]  # its world NED velocity (m/s)
        self.pending_sp: list | None = None  # PX4: the trajectory_setpoint not yet logged
        self.sp_logged_t = -math.inf  # PX4: vehicle s the logger last wrote it
        self.next_lps = t_s  # PX4: when vehicle_local_position_setpoint is due
        if px4:
            self.ulog = ULogWriter(int(t_s * 1e6))
            self.ulog.info("sys_name", "PX4")
            self.ulog.info("ver_hw", "SITL_MOCK")
            for d in params.defs:
                self.ulog.param(d.name, params[d.name], d.kind == "i")
            for name, fields in ULOG_TOPICS.items():
                self.ulog.topic(name, fields)
        else:
            self.df = DataFlashWriter()
            for name, fmt, cols in DF_MESSAGES:
                self.df.define(name, fmt, cols)
            us = int(t_s * 1e6)
            self.df.write("MSG", us, "ArduCopter V4.6.0 (sitl-mock)")
            self.df.write("MSG", us, "Frame: QUAD")
            for d in params.defs:
                self.df.write("PARM", us, d.name[:16], float(params[d.name]))
            self.df.write("ARM", us, 1, 0, 0, 0)

    def data(self) -> bytes:
        return bytes(self.ulog.buf if self.px4 else self.df.buf)


class OnboardLogs:
    """The vehicle's onboard logs: recorded by a step hook, served over the log protocol."""

    def __init__(self, server: MockServer) -> None:
        self.srv = server
        self.px4 = server.dialect.name == "px4"
        self.entries: list[LogEntry] = []
        self._rec: _Recording | None = None
        self._out_dir = Path(server.cfg.log_dir) / "onboard" if server.cfg.log_dir else None
        server.vehicle.step_hooks.append(self._on_step)

    # ------------------------------------------------------------------ recording
    def _on_step(self, v: Vehicle) -> None:
        if v.armed and self._rec is None:
            self._rec = _Recording(self.px4, v.t, self.srv.params, self.srv.dialect.mode_name(v))
        rec = self._rec
        if rec is None:
            return
        if not rec.px4:
            # the heading target: the yaw-rate command integrated while a velocity setpoint
            # is flown (ArduCopter's attitude target, without its shaping), else the heading
            if rec.des_yaw is not None and rec.vel_sp:
                rec.des_yaw += rec.yaw_cmd * (v.t - rec.des_t)
            else:
                rec.des_yaw = float(frames.state_to_ned(v.x)[2])
            rec.des_t = v.t
        if v.last_setpoint_t is not None and v.last_setpoint_t != rec.sp_t:
            rec.sp_t = v.last_setpoint_t
            self._setpoint(rec, v)
        mode = self.srv.dialect.mode_name(v)
        if mode != rec.mode:
            rec.mode = mode
            self._status(rec, v)
        if rec.px4:
            self._px4_logger(rec, v)
        if v.t + 1e-9 >= rec.next_sample:
            rec.next_sample += 1.0 / (SAMPLE_HZ if rec.px4 else SAMPLE_HZ_ARDUPILOT)
            self._sample(rec, v)
        if not v.armed:
            self._finish(rec, v)

    def _setpoint(self, rec: _Recording, v: Vehicle) -> None:
        sp = v.setpoint
        if sp is None:
            return
        us = int(v.t * 1e6)
        nan3 = [math.nan] * 3
        if sp.kind == "vel":
            v_ned = frames.enu_to_ned(frames.body_to_world_enu(sp.u_flu[0:3], float(v.x[3])))
            rec.yaw_cmd = -float(sp.u_flu[3])
            rec.vel_sp = True
            pos = nan3
        else:
            rec.vel_sp = False
            v_ned = np.array(nan3)
            pos = [float(a) for a in (sp.pos_ned if sp.pos_ned is not None else nan3)]
            rec.yaw_cmd = 0.0
        rec.v_ned_sp = [float(a) if math.isfinite(a) else 0.0 for a in v_ned]
        if rec.px4:  # logged by _px4_logger at PX4's interval, with its own timestamp
            rec.pending_sp = [us, *pos, *[float(a) for a in v_ned], *nan3, *nan3, math.nan,
                              rec.yaw_cmd]
        else:
            # ArduCopter's Log_Write_Guided_Position_Target: its cm targets times 0.01 (m, m/s)
            p_neu = [0.0, 0.0, 0.0] if sp.kind == "vel" else [pos[0], pos[1], -pos[2]]
            vel = [0.0, 0.0, 0.0] if sp.kind != "vel" else [
                float(v_ned[0]), float(v_ned[1]), -float(v_ned[2])]
            rec.df.write("GUIP", us, 4 if sp.kind == "vel" else 2, *p_neu, 0, *vel, 0, 0, 0)

    def _px4_logger(self, rec: _Recording, v: Vehicle) -> None:
        """PX4's logger on the two setpoint topics: the latest trajectory_setpoint once
        :data:`PX4_SETPOINT_INTERVAL_S` has passed since the last written (with the time it
        was published), and every :data:`PX4_LPS_INTERVAL_S` the position controller's
        vehicle_local_position_setpoint (the velocity setpoint flown, now)."""
        if rec.pending_sp is not None and v.t + 1e-9 >= rec.sp_logged_t + \
                PX4_SETPOINT_INTERVAL_S:
            rec.ulog.data("trajectory_setpoint", rec.pending_sp)
            rec.pending_sp, rec.sp_logged_t = None, v.t
        if v.t + 1e-9 >= rec.next_lps:
            rec.next_lps += PX4_LPS_INTERVAL_S
            pos, _, yaw, _ = frames.state_to_ned(v.x)
            rate = rec.yaw_cmd if rec.vel_sp else 0.0
            rec.ulog.data("vehicle_local_position_setpoint",
                          [int(v.t * 1e6), *map(float, pos), *rec.v_ned_sp, 0.0, 0.0, 0.0,
                           0.0, 0.0, 0.0, float(yaw), rate])

    def _status(self, rec: _Recording, v: Vehicle) -> None:
        us = int(v.t * 1e6)
        if rec.px4:
            rec.ulog.data("vehicle_status", [us, PX4_NAV_STATE.get(rec.mode, 0),
                                             2 if v.armed else 1, 1, False])
        else:
            num = int(v.mode)  # type: ignore[arg-type]
            rec.df.write("MODE", us, num, num, 2)

    def _sample(self, rec: _Recording, v: Vehicle) -> None:
        us = int(v.t * 1e6)
        pos, vel, yaw, yawrate = frames.state_to_ned(v.x)
        a_fwd, a_right, _, _ = frames.body_flu_to_frd(v.v_dot)
        pitch = -math.atan2(float(a_fwd), 9.81)
        roll = math.atan2(float(a_right), 9.81)
        if rec.px4:
            rec.ulog.data("vehicle_local_position", [us, *map(float, pos), *map(float, vel),
                                                     float(yaw), True, True, True, True])
            rec.ulog.data("vehicle_attitude", [us, *_euler_to_quat(roll, pitch, float(yaw))])
            rec.ulog.data("vehicle_angular_velocity", [us, us, 0.0, 0.0, float(yawrate)])
            rec.ulog.data("vehicle_land_detected", [us, bool(v.on_ground)])
            return
        deg = math.degrees
        rec.df.write("XKF1", us, 0, deg(roll), deg(pitch), deg(float(yaw)) % 360.0,
                     *map(float, vel), float(vel[2]), *map(float, pos), 0, 0, 0, 0)
        rec.df.write("RATE", us, 0, 0, 0, 0, 0, 0, deg(rec.yaw_cmd), deg(float(yawrate)),
                     0, 0, 0, 0, 0)
        des = float(yaw) if rec.des_yaw is None else rec.des_yaw
        rec.df.write("ATT", us, deg(roll), deg(roll), deg(pitch), deg(pitch),
                     deg(des) % 360.0, deg(float(yaw)) % 360.0, 3)

    def _finish(self, rec: _Recording, v: Vehicle) -> None:
        if not rec.px4:
            rec.df.write("ARM", int(v.t * 1e6), 0, 0, 0, 0)
        first = 0 if self.px4 else 1
        data = rec.data()
        entry = LogEntry(first + len(self.entries), int(self.srv.epoch_start + v.t),
                         data, ".ulg" if self.px4 else ".bin", len(data))
        self.entries.append(entry)
        self._rec = None
        if self._out_dir is not None:  # a full disk costs the file, never the vehicle's loop
            with contextlib.suppress(OSError):
                self._out_dir.mkdir(parents=True, exist_ok=True)
            path = self._out_dir / f"log_{entry.log_id:03d}{entry.suffix}"
            if write_atomic(path, data):
                entry.path = path
        for old in self.entries[:-LOGS_IN_MEMORY]:
            if old.path is not None:
                old.data = None

    def _bytes(self, e: LogEntry) -> bytes:
        """The log's bytes (read back from its file once dropped from memory; empty if that
        file is gone)."""
        if e.data is not None:
            return e.data
        try:
            return e.path.read_bytes() if e.path is not None else b""
        except OSError:
            return b""

    # ------------------------------------------------------------------ protocol
    def _entry(self, log_id: int) -> LogEntry | None:
        return next((e for e in self.entries if e.log_id == log_id), None)

    def handle(self, link: Link, m: Any) -> None:
        """One LOG_* request from ``link``."""
        mtype = m.get_type()
        mav = link.mav
        if mtype == "LOG_REQUEST_LIST":
            if not self.entries:
                self.srv.emit(link, mav.log_entry_encode(0, 0, 0, 0, 0))
                return
            last = self.entries[-1].log_id
            lo, hi = int(m.start), min(int(m.end), last)
            for e in self.entries:
                if lo <= e.log_id <= hi:
                    self.srv.emit(link, mav.log_entry_encode(
                        e.log_id, len(self.entries), last, e.time_utc, e.size))
        elif mtype == "LOG_REQUEST_DATA":
            e = self._entry(int(m.id))
            if e is None:
                self.srv.count("log_unknown_id")
                return
            data = self._bytes(e)
            ofs, size = int(m.ofs), len(data)
            end = min(size, ofs + int(m.count), ofs + MAX_BURST * CHUNK)
            while ofs < end:
                chunk = data[ofs:min(end, ofs + CHUNK)]
                self.srv.emit(link, mav.log_data_encode(
                    e.log_id, ofs, len(chunk), list(chunk.ljust(CHUNK, b"\0"))))
                ofs += len(chunk)
            if ofs >= size:
                self.srv.emit(link, mav.log_data_encode(e.log_id, size, 0, [0] * CHUNK))
        elif mtype == "LOG_ERASE":
            self.entries.clear()
        # LOG_REQUEST_END: nothing streams beyond the burst already sent
