"""The mock's telemetry: message builders from the vehicle state, and per-link stream schedules.

All times are simulated: ``time_boot_ms``/``time_usec`` are the vehicle's clock and stream
rates are per simulated second. Positions are NED (m) from home, velocities NED (m/s), attitude
NED/FRD Euler angles (rad); the plant's ENU/FLU state is converted only via ``controller.frames``.
The autopilot-specific fields (HEARTBEAT identity and modes, software version) come from the
dialect (:mod:`sitl_mock.px4`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from controller import frames

from . import vehicle as V
from .links import Link

if TYPE_CHECKING:  # the dialect's interface, for annotations only (px4 imports this module)
    from .px4 import Dialect

EARTH_RADIUS_M = 6378137.0

# message ids
HEARTBEAT, SYS_STATUS, SYSTEM_TIME, GPS_RAW_INT = 0, 1, 2, 24
ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT = 30, 31, 32, 33
VFR_HUD, ALTITUDE, BATTERY_STATUS, AUTOPILOT_VERSION = 74, 141, 147, 148
HOME_POSITION, EXTENDED_SYS_STATE = 242, 245
GPS_GLOBAL_ORIGIN = 49  # on request only: the local frame's origin (the mock's home)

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


def default_rates(kind: str) -> dict[int, float]:
    """Default stream rates (Hz, simulated) of an 'api' or a 'gcs' link."""
    return dict(DEFAULT_RATES_API if kind == "api" else DEFAULT_RATES_GCS)


class Telemetry:
    """Builds the mock's messages for the current vehicle state (``noise``: sigma of the
    Gaussian noise on reported position, m, and velocity, m/s; ``home``: lat, lon deg, alt m
    AMSL; ``epoch_start``: Unix time s at simulated 0)."""

    def __init__(self, vehicle: V.Vehicle, dialect: Dialect, sysid: int,
                 home: tuple[float, float, float], noise: float, rng: np.random.Generator,
                 epoch_start: float) -> None:
        self.vehicle = vehicle
        self.dialect = dialect
        self.sysid = sysid
        self.home = home
        self.noise = float(noise)
        self.rng = rng
        self.epoch_start = epoch_start
        #: message id -> its builder (the mock has no message that is not here)
        self._builders: dict[int, Callable[[mavlink.MAVLink], Any]] = {
            HEARTBEAT: self._heartbeat, SYS_STATUS: self._sys_status,
            SYSTEM_TIME: self._system_time, LOCAL_POSITION_NED: self._local_position_ned,
            ATTITUDE: self._attitude, ATTITUDE_QUATERNION: self._attitude_quaternion,
            GLOBAL_POSITION_INT: self._global_position_int, GPS_RAW_INT: self._gps_raw_int,
            VFR_HUD: self._vfr_hud, ALTITUDE: self._altitude,
            BATTERY_STATUS: self._battery_status, HOME_POSITION: self._home_position,
            GPS_GLOBAL_ORIGIN: self._gps_global_origin,
            EXTENDED_SYS_STATE: self._extended_sys_state,
            AUTOPILOT_VERSION: self._autopilot_version,
        }

    def _boot_ms(self) -> int:
        return int(self.vehicle.t * 1000.0) & 0xFFFFFFFF

    def _usec(self) -> int:
        return int(self.vehicle.t * 1e6)

    def _measured_ned(self) -> tuple[np.ndarray, np.ndarray, float, float]:
        pos, vel, yaw, yawrate = frames.state_to_ned(self.vehicle.x)
        est = getattr(self.vehicle, "height_error", None)
        if est is not None and est.active:  # the estimate's height error (ENU up -> NED)
            v = self.vehicle
            pos[2] -= est.update(v.t, v.armed, v.on_ground, v.has_flown)
        if self.noise > 0:
            pos = pos + self.rng.normal(0.0, self.noise, 3)
            vel = vel + self.rng.normal(0.0, self.noise, 3)
        return pos, vel, yaw, yawrate

    def _euler(self) -> tuple[float, float, float, float]:
        """(roll, pitch, yaw NED rad, yawspeed NED rad/s); tilt from body acceleration."""
        g = 9.81
        a_fwd, a_right, _, _ = frames.body_flu_to_frd(self.vehicle.v_dot)
        pitch = -math.atan2(float(a_fwd), g)  # nose down to accelerate forward
        roll = math.atan2(float(a_right), g)  # right wing down to accelerate right
        _, _, yaw_ned, yawrate_ned = frames.state_to_ned(self.vehicle.x)
        return roll, pitch, yaw_ned, yawrate_ned

    def _global(self, pos_ned: np.ndarray) -> tuple[int, int, float]:
        lat0, lon0, alt0 = self.home
        lat = lat0 + math.degrees(pos_ned[0] / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(pos_ned[1] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), alt0 - float(pos_ned[2])

    def build(self, mav: mavlink.MAVLink, msg_id: int) -> Any | None:
        """The message ``msg_id`` for the current state, or None if the mock has no such."""
        builder = self._builders.get(msg_id)
        return None if builder is None else builder(mav)

    # ------------------------------------------------------------------ one builder per id
    def _heartbeat(self, mav: mavlink.MAVLink) -> Any:
        base, custom, status = self.dialect.heartbeat(self.vehicle)
        return mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, self.dialect.autopilot, base, custom, status, 3,
        )

    def _sys_status(self, mav: mavlink.MAVLink) -> Any:
        volt, cur, rem = self._battery()
        return mav.sys_status_encode(
            SENSOR_BITS, SENSOR_BITS, self._health(), 150, int(volt * 1000), int(cur * 100),
            rem, 0, 0, 0, 0, 0, 0,
        )

    def _system_time(self, mav: mavlink.MAVLink) -> Any:
        return mav.system_time_encode(
            int((self.epoch_start + self.vehicle.t) * 1e6), self._boot_ms()
        )

    def _local_position_ned(self, mav: mavlink.MAVLink) -> Any:
        pos, vel, _, _ = self._measured_ned()
        return mav.local_position_ned_encode(
            self._boot_ms(), *[float(a) for a in pos], *[float(a) for a in vel]
        )

    def _attitude(self, mav: mavlink.MAVLink) -> Any:
        roll, pitch, yaw, yawspeed = self._euler()
        return mav.attitude_encode(self._boot_ms(), roll, pitch, yaw, 0.0, 0.0, yawspeed)

    def _attitude_quaternion(self, mav: mavlink.MAVLink) -> Any:
        roll, pitch, yaw, yawspeed = self._euler()
        q = _quaternion(roll, pitch, yaw)
        return mav.attitude_quaternion_encode(
            self._boot_ms(), *q, 0.0, 0.0, yawspeed, [0.0, 0.0, 0.0, 0.0]
        )

    def _global_position_int(self, mav: mavlink.MAVLink) -> Any:
        pos, vel, yaw, _ = self._measured_ned()
        lat, lon, alt = self._global(pos)
        hdg = int(round(math.degrees(yaw) * 100)) % 36000
        return mav.global_position_int_encode(
            self._boot_ms(), lat, lon, int(alt * 1000), int(-pos[2] * 1000),
            int(vel[0] * 100), int(vel[1] * 100), int(vel[2] * 100), hdg,
        )

    def _gps_raw_int(self, mav: mavlink.MAVLink) -> Any:
        pos, vel, yaw, _ = self._measured_ned()
        lat, lon, alt = self._global(pos)
        gs = math.hypot(vel[0], vel[1])
        cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) * 100)) % 36000
        fix, sats = (3, 12) if self.dialect.gps_ok(self.vehicle) else (1, 0)  # 3D fix / no fix
        return mav.gps_raw_int_encode(
            self._usec(), fix, lat, lon, int(alt * 1000), 80, 120, int(gs * 100), cog, sats,
        )

    def _vfr_hud(self, mav: mavlink.MAVLink) -> Any:
        v = self.vehicle
        pos, vel, yaw, _ = self._measured_ned()
        gs = math.hypot(vel[0], vel[1])
        alt = self.home[2] - float(pos[2])
        thr = 50 if v.armed and not v.on_ground else 0
        return mav.vfr_hud_encode(
            gs, gs, int(math.degrees(yaw)) % 360, thr, alt, -float(vel[2])
        )

    def _altitude(self, mav: mavlink.MAVLink) -> Any:
        pos, _, _, _ = self._measured_ned()
        up = -float(pos[2])
        amsl = self.home[2] + up
        return mav.altitude_encode(
            self._usec(), amsl, amsl, up, up, float("nan"), up
        )

    def _battery_status(self, mav: mavlink.MAVLink) -> Any:
        volt, cur, rem = self._battery()
        cell = int(volt / 4 * 1000)
        voltages = [cell] * 4 + [65535] * 6
        used_mah = int((1.0 - self.vehicle.battery_remaining) * 5000)
        return mav.battery_status_encode(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
            voltages, int(cur * 100), used_mah, -1, rem,
        )

    def _home_position(self, mav: mavlink.MAVLink) -> Any:
        lat0, lon0, alt0 = self.home
        return mav.home_position_encode(
            int(round(lat0 * 1e7)), int(round(lon0 * 1e7)), int(alt0 * 1000),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._usec(),
        )

    def _gps_global_origin(self, mav: mavlink.MAVLink) -> Any:
        """LOCAL_POSITION_NED is from home: home is the EKF origin."""
        lat0, lon0, alt0 = self.home
        return mav.gps_global_origin_encode(
            int(round(lat0 * 1e7)), int(round(lon0 * 1e7)), int(alt0 * 1000), self._usec())

    def _extended_sys_state(self, mav: mavlink.MAVLink) -> Any:
        return mav.extended_sys_state_encode(0, self.vehicle.landed_state())

    def _autopilot_version(self, mav: mavlink.MAVLink) -> Any:
        uid2 = [0] * 18
        return mav.autopilot_version_encode(
            self.dialect.capabilities, self.dialect.flight_sw_version, 0, 0, 0,
            [0] * 8, [0] * 8, [0] * 8,
            0x26AC, 0x0011, 0x4D4F434B00000000 + self.sysid, uid2,
        )

    def _health(self) -> int:
        """SYS_STATUS onboard_control_sensors_health: all healthy, but GPS and the pre-arm
        check only once the dialect says the GPS is usable."""
        if self.dialect.gps_ok(self.vehicle):
            return SENSOR_BITS
        return SENSOR_BITS & ~(mavlink.MAV_SYS_STATUS_SENSOR_GPS
                               | mavlink.MAV_SYS_STATUS_PREARM_CHECK)

    def _battery(self) -> tuple[float, float, int]:
        v = self.vehicle
        volt = 14.0 + 2.8 * v.battery_remaining
        cur = (8.0 if not v.on_ground else 1.5) if v.armed else 0.3
        return volt, cur, int(round(v.battery_remaining * 100))


def due_messages(link: Link, t: float) -> list[int]:
    """Message ids whose stream on ``link`` is due at simulated ``t`` (s); reschedules them
    (one period on, or from ``t`` if the schedule fell behind: no bursts of catch-up)."""
    due: list[int] = []
    for msg_id, when in link.next_due.items():
        if when <= t + 1e-9:
            interval = link.intervals.get(msg_id, 0.0)
            if interval <= 0:
                continue
            due.append(msg_id)
            nxt = when + interval
            link.next_due[msg_id] = nxt if nxt > t else t + interval
    return due


def next_due(links: list[Link]) -> float | None:
    """Simulated time of the soonest scheduled message on any link (None: all streams off)."""
    soonest: float | None = None
    for link in links:
        for msg_id, when in link.next_due.items():
            if link.intervals.get(msg_id, 0.0) > 0 and (soonest is None or when < soonest):
                soonest = when
    return soonest


def set_interval(link: Link, msg_id: int, interval_us: float, t: float) -> None:
    """MAV_CMD_SET_MESSAGE_INTERVAL semantics: < 0 off, 0 default, else the period (us,
    at least 1 ms); the stream restarts at simulated ``t``."""
    if interval_us < 0:
        link.intervals[msg_id] = 0.0
    elif interval_us == 0:
        link.intervals[msg_id] = link.default_intervals.get(msg_id, 0.0)
    else:
        link.intervals[msg_id] = max(interval_us * 1e-6, 1e-3)
    link.next_due[msg_id] = t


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
