"""A fake :class:`gcs.link.VehicleLink` for engine unit tests: the same public API over a
small kinematic PX4-like (default) or ArduCopter-like (``autopilot="ardupilot"``) vehicle
simulated in this process (no sockets).

The vehicle (paper frame ENU/FLU): in OFFBOARD its body velocities and yaw rate follow the
last setpoint at once; in Hold (AUTO.LOITER) it stops; in AUTO.LAND it descends at
``land_speed`` until on the ground, then disarms itself after 0.3 s (PX4's COM_DISARM_LAND).
Vehicle time advances ``time_scale`` times faster than wall time in ``step_s`` steps, and
every step publishes LOCAL_POSITION_NED + ATTITUDE (+ the other telemetry) as a new
:class:`gcs.link.TelemetryState`. Knobs: ``refuse_modes`` (custom modes whose DO_SET_MODE is
denied), :meth:`freeze` (the vehicle's world stops: no time, no telemetry, like a stalled
SITL), ``offboard_timeout_s`` (OFFBOARD without setpoints for that long -> Hold).

ArduCopter dialect (the behaviour of ardupilot-guided-facts): HEARTBEAT autopilot 3, type
quadrotor, ``custom_mode`` the Copter mode number, starting in STABILIZE; arming is refused
(FAILED + a "PreArm: ..." STATUSTEXT) until ``prearm_s`` of vehicle time after start, and in
any mode but GUIDED here; velocity setpoints act only in GUIDED and only when airborne (on the
ground GUIDED ignores them: MAV_CMD_NAV_TAKEOFF climbs at ``takeoff_speed`` to its param7);
after ``GUID_TIMEOUT`` (parameter, default 3 s) without a setpoint the target becomes zero,
still in GUIDED; BRAKE stops; LAND descends and disarms ``DISARM_DELAY`` (2 s) after
touchdown. Parameters: :meth:`get_param` / :meth:`set_param` (GUID_TIMEOUT clamped to
0.1-5 s, DISARM_DELAY); ``param_log`` records every set. No LOCAL_POSITION_NED until
``ekf_s`` of vehicle time (the EKF's GPS lock).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from controller import frames
from gcs.autopilot import ARDUPILOT, PX4, Autopilot
from gcs.link import CommandResult, LinkError, TelemetryState, mavlink, px4_custom_mode
from mavcommon import ardupilot as apm
from mavcommon.px4 import MODE_HOLD, MODE_LAND, MODE_OFFBOARD

AP_GUIDED, AP_BRAKE, AP_LAND, AP_STABILIZE = (apm.GUIDED,), (apm.BRAKE,), (apm.LAND,), (0,)

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ON_GROUND, IN_AIR = mavlink.MAV_LANDED_STATE_ON_GROUND, mavlink.MAV_LANDED_STATE_IN_AIR
SENSORS = 0x3F


class FakeLink:
    """Drop-in for VehicleLink (constructor and public methods the engine uses)."""

    #: the last instance built (tests reach the vehicle of a session through it)
    last: FakeLink | None = None

    def __init__(
        self,
        url: str,
        *,
        signing_key: bytes | None = None,
        tlog_path: Any = None,
        time_scale: float = 1.0,
        on_event: Callable[[str, str, dict[str, Any]], None] | None = None,
        step_s: float = 0.01,
        land_speed: float = 1.5,
        autopilot: str = "px4",
        prearm_s: float = 2.0,
        ekf_s: float = 0.0,
        takeoff_speed: float = 1.0,
    ) -> None:
        self.url = url
        self.ardupilot = autopilot == "ardupilot"
        self.prearm_s = prearm_s
        self.ekf_s = ekf_s
        self.takeoff_speed = takeoff_speed
        self.params: dict[str, float] = {"GUID_TIMEOUT": 3.0, "DISARM_DELAY": 2.0}
        #: (vehicle ms, name, value) of every PARAM_SET applied
        self.param_log: list[tuple[float, str, float]] = []
        #: (vehicle ms, command) of every COMMAND_LONG / mode request (ArduPilot dialect)
        self.commands: list[tuple[float, int]] = []
        self._takeoff_alt: float | None = None
        #: vehicle ms of the first velocity setpoint received (None: none yet)
        self.first_setpoint_ms: float | None = None
        self.time_scale = float(time_scale)
        self.on_event = on_event
        self.step_s = step_s
        self.land_speed = land_speed
        self.refuse_modes: set[tuple[int, ...]] = set()
        self.offboard_timeout_s = 0.5
        self.sent_setpoints = 0
        self.statustexts: list[tuple[float, int, str]] = []
        self.mode_requests: list[tuple[int, ...]] = []
        self._cond = threading.Condition()
        self._x = np.zeros(8)
        self._u = np.zeros(4)
        self._u_vehicle_ms = 0.0
        self._t_ms = 1000.0
        self._mode: tuple[int, ...] = AP_STABILIZE if self.ardupilot else MODE_HOLD
        self._t0_ms = self._t_ms
        self._armed = False
        self._on_ground_since: float | None = 0.0
        self._heartbeats = 0
        self._frozen_until = 0.0
        self._stop = threading.Event()
        self._state = TelemetryState()
        self._thread = threading.Thread(target=self._run, name="fake-vehicle", daemon=True)
        FakeLink.last = self

    # ------------------------------------------------------------------ vehicle
    def freeze(self, wall_s: float) -> None:
        """Stop the vehicle's world for ``wall_s`` wall seconds (no time passes, nothing sent)."""
        with self._cond:
            self._frozen_until = time.monotonic() + wall_s

    def _run(self) -> None:
        next_wall = time.monotonic()
        n = 0
        while not self._stop.is_set():
            next_wall += self.step_s / self.time_scale
            time.sleep(max(0.0, next_wall - time.monotonic()))
            with self._cond:
                if time.monotonic() < self._frozen_until:
                    next_wall = time.monotonic()
                    continue
                self._advance(self.step_s)
                n += 1
                self._publish(heartbeat=n % max(1, round(0.25 / self.step_s)) == 0)
                self._cond.notify_all()

    @property
    def vehicle_s(self) -> float:
        """Vehicle time since start (s)."""
        return (self._t_ms - self._t0_ms) / 1000.0

    def _advance(self, dt: float) -> None:
        if self.ardupilot:
            self._advance_ardupilot(dt)
            return
        self._t_ms += dt * 1000.0
        x = self._x
        u = np.zeros(4)
        if self._armed and self._mode == MODE_OFFBOARD:
            if (self._t_ms - self._u_vehicle_ms) / 1000.0 > self.offboard_timeout_s:
                self._mode = MODE_HOLD  # offboard-loss failsafe
            else:
                u = self._u
        elif self._armed and self._mode == MODE_LAND:
            u = np.array([0.0, 0.0, -self.land_speed, 0.0])
        if not self._armed:
            u = np.zeros(4)
        x[0:3] += frames.body_to_world_enu(u[0:3], float(x[3])) * dt
        x[3] = float(frames.wrap_angle(x[3] + u[3] * dt))
        x[4:8] = u
        if x[2] <= 0.0:
            x[2] = 0.0
            x[4:8] = np.maximum(x[4:8], 0.0) if x[6] > 0 else 0.0
            if self._on_ground_since is None:
                self._on_ground_since = self._t_ms
            if (
                self._armed
                and self._mode == MODE_LAND
                and self._t_ms - self._on_ground_since > 300.0
            ):
                self._armed = False
        else:
            self._on_ground_since = None

    def _advance_ardupilot(self, dt: float) -> None:
        self._t_ms += dt * 1000.0
        x = self._x
        u = np.zeros(4)
        airborne = x[2] > 0.05
        if self._armed and self._mode == AP_GUIDED:
            if self._takeoff_alt is not None:
                err = self._takeoff_alt - x[2]
                u = np.array([0.0, 0.0, float(np.clip(2.0 * err, -1, 1)) * self.takeoff_speed, 0])
                if abs(err) < 0.02:
                    self._takeoff_alt = None
            elif airborne and (self._t_ms - self._u_vehicle_ms) / 1000.0 <= self.params[
                "GUID_TIMEOUT"
            ]:
                u = self._u
        elif self._armed and self._mode == AP_LAND:
            u = np.array([0.0, 0.0, -self.land_speed, 0.0])
        x[0:3] += frames.body_to_world_enu(u[0:3], float(x[3])) * dt
        x[3] = float(frames.wrap_angle(x[3] + u[3] * dt))
        x[4:8] = u
        if x[2] <= 0.0:
            x[2] = 0.0
            x[4:8] = np.maximum(x[4:8], 0.0) if x[6] > 0 else 0.0
            if self._on_ground_since is None:
                self._on_ground_since = self._t_ms
            delay_ms = self.params["DISARM_DELAY"] * 1000.0
            if self._armed and self._mode == AP_LAND and self._t_ms - self._on_ground_since > (
                delay_ms
            ):
                self._armed = False
        else:
            self._on_ground_since = None

    def _publish(self, heartbeat: bool) -> None:
        if self.ardupilot:
            self._publish_ardupilot(heartbeat)
            return
        pos, vel, yaw, yawrate = frames.state_to_ned(self._x)
        now = time.monotonic()
        t = int(self._t_ms)
        if heartbeat:
            self._heartbeats += 1
        landed = ON_GROUND if (self._x[2] <= 0.05 and self._x[6] <= 0.0) else IN_AIR
        self._state = TelemetryState(
            connected=True,
            vehicle_sysid=1,
            vehicle_compid=1,
            vehicle_type=mavlink.MAV_TYPE_QUADROTOR,
            autopilot=mavlink.MAV_AUTOPILOT_PX4,
            base_mode=CUSTOM | (ARMED if self._armed else 0),
            custom_mode=px4_custom_mode(*self._mode),
            heartbeat_wall=now if heartbeat else self._state.heartbeat_wall or now,
            heartbeats=self._heartbeats,
            pos_ned=tuple(float(v) for v in pos),
            vel_ned=tuple(float(v) for v in vel),
            lpn_time_ms=t,
            lpn_wall=now,
            yaw_ned=float(yaw),
            yawspeed_ned=float(yawrate),
            att_time_ms=t,
            att_wall=now,
            landed_state=landed,
            ess_wall=now,
            sensors_present=SENSORS,
            sensors_health=SENSORS,
            sensors_enabled=SENSORS,
            sys_status_wall=now,
            battery_voltage_v=16.0,
            battery_remaining_pct=90,
            vehicle_time_ms=t,
            vehicle_time_wall=now,
        )

    def _publish_ardupilot(self, heartbeat: bool) -> None:
        pos, vel, yaw, yawrate = frames.state_to_ned(self._x)
        now = time.monotonic()
        t = int(self._t_ms)
        if heartbeat:
            self._heartbeats += 1
        landed = ON_GROUND if (self._x[2] <= 0.05 and self._x[6] <= 0.0) else IN_AIR
        ekf = self.vehicle_s >= self.ekf_s
        prev = self._state
        self._state = TelemetryState(
            connected=True,
            vehicle_sysid=1,
            vehicle_compid=1,
            vehicle_type=mavlink.MAV_TYPE_QUADROTOR,
            autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode=apm.copter_base_mode(self._mode[0], self._armed),
            custom_mode=self._mode[0],
            heartbeat_wall=now if heartbeat else prev.heartbeat_wall or now,
            heartbeats=self._heartbeats,
            pos_ned=tuple(float(v) for v in pos) if ekf else None,
            vel_ned=tuple(float(v) for v in vel) if ekf else None,
            lpn_time_ms=t if ekf else None,
            lpn_wall=now if ekf else None,
            yaw_ned=float(yaw),
            yawspeed_ned=float(yawrate),
            att_time_ms=t,
            att_wall=now,
            landed_state=landed,
            ess_wall=now,
            sensors_present=SENSORS,
            sensors_health=SENSORS,
            sensors_enabled=SENSORS,
            sys_status_wall=now,
            battery_voltage_v=16.0,
            battery_remaining_pct=90,
            vehicle_time_ms=t,
            vehicle_time_wall=now,
        )

    # ------------------------------------------------------------------ VehicleLink API
    @property
    def autopilot(self) -> Autopilot:
        return ARDUPILOT if self.ardupilot else PX4

    def start(self) -> None:
        with self._cond:
            self._publish(heartbeat=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)

    def telemetry(self) -> TelemetryState:
        return self._state

    #: the real link's lockstep API: a fake vehicle runs on the wall clock
    lockstep = False
    lockstep_requested = False
    lockstep_grants = 0

    def now_wall(self) -> float:
        """The link's "now" for wall-time rules: the wall clock (no lockstep)."""
        return time.monotonic()

    def wait_for(
        self, predicate: Callable[[TelemetryState], bool], timeout_wall_s: float
    ) -> TelemetryState | None:
        deadline = time.monotonic() + timeout_wall_s
        with self._cond:
            while True:
                if predicate(self._state):
                    return self._state
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    return None
                self._cond.wait(min(left, 0.05))

    def wait_position(self, after_ms: float, timeout_wall_s: float) -> TelemetryState | None:
        return self.wait_for(
            lambda s: s.lpn_time_ms is not None and s.lpn_time_ms >= after_ms, timeout_wall_s
        )

    def wait_heartbeat(self, timeout_wall_s: float) -> TelemetryState:
        st = self.wait_for(lambda s: s.connected, timeout_wall_s)
        if st is None:
            raise LinkError(f"no vehicle HEARTBEAT on {self.url}")
        return st

    def request_streams(
        self, rates_hz: dict[int, float], timeout_wall_s: float = 1.0
    ) -> dict[int, CommandResult]:
        cmd = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        ok = mavlink.MAV_RESULT_ACCEPTED
        return {mid: CommandResult(cmd, ok, (ok,), 1) for mid in rates_hz}

    def _request_mode(self, mode: tuple[int, ...]) -> int:
        with self._cond:
            self.mode_requests.append(mode)
            if mode in self.refuse_modes:
                return mavlink.MAV_RESULT_DENIED
            if self.ardupilot:
                self.commands.append((self._t_ms, mavlink.MAV_CMD_DO_SET_MODE))
                if mode != AP_GUIDED:
                    self._takeoff_alt = None
                self._mode = mode
                return mavlink.MAV_RESULT_ACCEPTED
            if mode == MODE_OFFBOARD and (self._t_ms - self._u_vehicle_ms) > 500.0:
                return mavlink.MAV_RESULT_DENIED  # PX4: no setpoint stream, no OFFBOARD
            self._mode = mode
            return mavlink.MAV_RESULT_ACCEPTED

    def set_mode(
        self,
        mode: tuple[int, ...],
        *,
        timeout_wall_s: float = 3.0,
        ack_timeout_wall_s: float = 1.0,
    ) -> tuple[bool, CommandResult]:
        hb = self._state.heartbeats
        r = self._request_mode(mode)
        res = CommandResult(mavlink.MAV_CMD_DO_SET_MODE, r, (r,), 1)
        if r != mavlink.MAV_RESULT_ACCEPTED:
            return False, res
        ap = self.autopilot
        st = self.wait_for(
            lambda s: s.heartbeats > hb and ap.in_mode(s.custom_mode, mode), timeout_wall_s
        )
        return st is not None, res

    def send_command_nowait(self, command: int, params: tuple[float, ...] = ()) -> bool:
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            if self.ardupilot:
                self._request_mode((int(params[1]),))
            else:
                self._request_mode((int(params[1]), int(params[2])))
        return True

    def command_long(
        self,
        command: int,
        params: tuple[float, ...] = (),
        *,
        timeout_wall_s: float = 1.0,
        retries: int = 3,
        accept_in_progress: bool = False,
    ) -> CommandResult:
        """NAV_TAKEOFF (ArduPilot dialect: armed, in GUIDED, on the ground); others DENIED."""
        r = mavlink.MAV_RESULT_DENIED
        with self._cond:
            self.commands.append((self._t_ms, command))
            if (
                self.ardupilot
                and command == mavlink.MAV_CMD_NAV_TAKEOFF
                and self._armed
                and self._mode == AP_GUIDED
            ):
                self._takeoff_alt = float(params[6])
                r = mavlink.MAV_RESULT_ACCEPTED
            elif self.ardupilot and command == mavlink.MAV_CMD_NAV_TAKEOFF:
                r = mavlink.MAV_RESULT_FAILED
        return CommandResult(command, r, (r,), 1)

    def get_param(
        self, name: str, *, timeout_wall_s: float = 1.0, retries: int = 2
    ) -> float | None:
        with self._cond:
            return self.params.get(name)

    def get_params(
        self, names, *, timeout_wall_s: float = 1.0, retries: int = 2, batch: int = 10
    ) -> dict[str, float | None]:
        with self._cond:
            return {n: self.params.get(n) for n in names}

    def set_param(
        self, name: str, value: float, *, timeout_wall_s: float = 1.0, retries: int = 2
    ) -> float | None:
        with self._cond:
            if name not in self.params:
                return None
            if name == "GUID_TIMEOUT":
                value = float(np.clip(value, *apm.GUID_TIMEOUT_RANGE))
            self.params[name] = float(value)
            self.param_log.append((self._t_ms, name, float(value)))
            return self.params[name]

    def arm(
        self, arm: bool = True, *, force: bool = False, timeout_wall_s: float = 3.0
    ) -> tuple[bool, CommandResult]:
        with self._cond:
            if self.ardupilot and arm and not self._armed:
                why = ""
                if self.vehicle_s < self.prearm_s:
                    why = "PreArm: EKF3 waiting for GPS config data"
                elif self._mode != AP_GUIDED:
                    why = "Arm: Mode not armable"
                if why:
                    self.statustexts.append((time.monotonic(), 3, why))
                    bad = mavlink.MAV_RESULT_FAILED
                    cmd = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
                    return False, CommandResult(cmd, bad, (bad,), 1)
            self._armed = arm
        ok = mavlink.MAV_RESULT_ACCEPTED
        res = CommandResult(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, ok, (ok,), 1)
        return self.wait_for(lambda s: s.armed == arm, timeout_wall_s) is not None, res

    def send_body_velocity_setpoint(self, u_flu: np.ndarray) -> bool:
        vx, vy, vz, yr = frames.command_to_body_ned_setpoint(np.asarray(u_flu, dtype=float))
        with self._cond:
            self._u = frames.body_ned_setpoint_to_command(vx, vy, vz, yr)
            self._u_vehicle_ms = self._t_ms
            if self.first_setpoint_ms is None:
                self.first_setpoint_ms = self._t_ms
            if self.ardupilot and self._mode == AP_GUIDED and self._x[2] > 0.05:
                self._takeoff_alt = None  # a velocity target replaces the take-off climb
        self.sent_setpoints += 1
        return True

    def recent_statustext(self, since_wall: float) -> str:
        return "; ".join(t for (w, _s, t) in self.statustexts if w >= since_wall)


__all__ = [
    "AP_BRAKE",
    "AP_GUIDED",
    "AP_LAND",
    "MODE_HOLD",
    "MODE_LAND",
    "MODE_OFFBOARD",
    "FakeLink",
]
