"""A fake :class:`gcs.link.VehicleLink` for engine unit tests: the same public API over a
small kinematic PX4-like vehicle simulated in this process (no sockets).

The vehicle (paper frame ENU/FLU): in OFFBOARD its body velocities and yaw rate follow the
last setpoint at once; in Hold (AUTO.LOITER) it stops; in AUTO.LAND it descends at
``land_speed`` until on the ground, then disarms itself after 0.3 s (PX4's COM_DISARM_LAND).
Vehicle time advances ``time_scale`` times faster than wall time in ``step_s`` steps, and
every step publishes LOCAL_POSITION_NED + ATTITUDE (+ the other telemetry) as a new
:class:`gcs.link.TelemetryState`. Knobs: ``refuse_modes`` (custom modes whose DO_SET_MODE is
denied), :meth:`freeze` (the vehicle's world stops: no time, no telemetry, like a stalled
SITL), ``offboard_timeout_s`` (OFFBOARD without setpoints for that long -> Hold).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from controller import frames
from gcs.link import CommandResult, LinkError, TelemetryState, mavlink, px4_custom_mode
from mavcommon.px4 import MODE_HOLD, MODE_LAND, MODE_OFFBOARD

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
    ) -> None:
        self.url = url
        self.time_scale = float(time_scale)
        self.on_event = on_event
        self.step_s = step_s
        self.land_speed = land_speed
        self.refuse_modes: set[tuple[int, int]] = set()
        self.offboard_timeout_s = 0.5
        self.sent_setpoints = 0
        self.statustexts: list[tuple[float, int, str]] = []
        self.mode_requests: list[tuple[int, int]] = []
        self._cond = threading.Condition()
        self._x = np.zeros(8)
        self._u = np.zeros(4)
        self._u_vehicle_ms = 0.0
        self._t_ms = 1000.0
        self._mode = MODE_HOLD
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

    def _advance(self, dt: float) -> None:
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

    def _publish(self, heartbeat: bool) -> None:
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

    # ------------------------------------------------------------------ VehicleLink API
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

    def _request_mode(self, mode: tuple[int, int]) -> int:
        with self._cond:
            self.mode_requests.append(mode)
            if mode in self.refuse_modes:
                return mavlink.MAV_RESULT_DENIED
            if mode == MODE_OFFBOARD and (self._t_ms - self._u_vehicle_ms) > 500.0:
                return mavlink.MAV_RESULT_DENIED  # PX4: no setpoint stream, no OFFBOARD
            self._mode = mode
            return mavlink.MAV_RESULT_ACCEPTED

    def set_mode(
        self, mode: tuple[int, int], *, timeout_wall_s: float = 3.0, ack_timeout_wall_s: float = 1.0
    ) -> tuple[bool, CommandResult]:
        hb = self._state.heartbeats
        r = self._request_mode(mode)
        res = CommandResult(mavlink.MAV_CMD_DO_SET_MODE, r, (r,), 1)
        if r != mavlink.MAV_RESULT_ACCEPTED:
            return False, res
        target = px4_custom_mode(*mode)
        st = self.wait_for(
            lambda s: s.heartbeats > hb and (s.custom_mode & 0xFFFF0000) == target,
            timeout_wall_s,
        )
        return st is not None, res

    def send_command_nowait(self, command: int, params: tuple[float, ...] = ()) -> bool:
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            self._request_mode((int(params[1]), int(params[2])))
        return True

    def arm(
        self, arm: bool = True, *, force: bool = False, timeout_wall_s: float = 3.0
    ) -> tuple[bool, CommandResult]:
        with self._cond:
            self._armed = arm
        ok = mavlink.MAV_RESULT_ACCEPTED
        res = CommandResult(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, ok, (ok,), 1)
        return self.wait_for(lambda s: s.armed == arm, timeout_wall_s) is not None, res

    def send_body_velocity_setpoint(self, u_flu: np.ndarray) -> bool:
        vx, vy, vz, yr = frames.command_to_body_ned_setpoint(np.asarray(u_flu, dtype=float))
        with self._cond:
            self._u = frames.body_ned_setpoint_to_command(vx, vy, vz, yr)
            self._u_vehicle_ms = self._t_ms
        self.sent_setpoints += 1
        return True

    def recent_statustext(self, since_wall: float) -> str:
        return "; ".join(t for (w, _s, t) in self.statustexts if w >= since_wall)


__all__ = ["MODE_HOLD", "MODE_LAND", "MODE_OFFBOARD", "FakeLink"]
