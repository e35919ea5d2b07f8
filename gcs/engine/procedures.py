"""Flight procedures the session runs on its control thread: mode changes, arming, the
station-keeping stream, external-control (PX4 OFFBOARD, ArduPilot GUIDED) entry, take-off,
hold, land (the abort sequence is :mod:`gcs.engine.interrupts`).

Everything that differs between autopilots is in the vehicle's autopilot module
(:mod:`gcs.autopilot`, picked from its HEARTBEAT): its modes, telemetry rates, and the arm,
lift-off and external-mode-entry sequences, which it runs through this class's
:class:`gcs.autopilot.FlightOps` services (:meth:`Procedures.set_mode`, :meth:`~.stream`,
:meth:`~.wait_for_state`, :meth:`~.fail`, ``emit``). Nothing here tests which autopilot it is.

Setpoints come only from a stream loop, one per control period, each computed from that
period's fresh telemetry and passed through the safety gate (:mod:`gcs.safety`). Nothing
ever re-sends an old setpoint: if a loop stalls, dies or its telemetry goes stale, the stream
stops; then the vehicle's own offboard-loss failsafe (PX4: COM_OF_LOSS_T, then COM_OBL_RC_ACT)
takes over, or, for an autopilot without one (ArduPilot GUIDED), the engine commands its Hold
(:mod:`gcs.engine.watchdog`, and the Hold every stop of a stream ends in).

Take-off: the autopilot's lift-off (PX4: ~1 s of setpoints on the ground -> OFFBOARD;
ArduPilot: MAV_CMD_NAV_TAKEOFF in GUIDED), then a station-keeping climb and turn to the
reference's start heading on LOCAL_POSITION_NED, then Hold.

Waits are in vehicle time (:mod:`gcs.engine.clock`): a vehicle whose clock stops does not
fail a procedure by the stop alone. Paper frame (ENU/FLU); MAVLink conversions only via
``controller.frames`` (the link calls them).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, NoReturn

import numpy as np

from controller import frames
from controller.disturbance import DisturbanceObserver
from controller.lyapunov import auxiliary_law, saturate
from gcs.autopilot import Autopilot, ModeId, Prepared, TakeoffPlan
from gcs.engine.climb import ClimbSettled
from gcs.engine.clock import wait_verdict
from gcs.engine.state import FlightState, landed_disarmed
from gcs.engine.types import (
    Interrupt,
    InterruptBox,
    Interrupted,
    Phase,
    PreflightReport,
    SessionError,
)
from gcs.events import EventKind
from gcs.link import TelemetryState, VehicleLink, mavlink
from gcs.mission import Mission
from gcs.record import FlightRecord
from gcs.safety import GateAction, GateDecision, Limits, SafetyMonitor

#: Interrupts a stream or a wait takes by default.
STOPS = (Interrupt.ABORT, Interrupt.LAND, Interrupt.PAUSE)
#: LOCAL_POSITION_NED / ATTITUDE samples requested per control period (rate = this / delta,
#: vehicle time). 2, not 1: a lost or late sample is then covered by the next one within the
#: same period instead of costing a whole period.
STATE_SAMPLES_PER_PERIOD = 2.0
#: Position gain of :meth:`Procedures.station_keep_u` (1/s).
STATION_KEEP_KP = 1.0

EmitFn = Callable[..., None]


class Procedures:
    """The procedures of one flight. Run only on the session's control thread.

    ``link_of`` returns the session's link (None before connect); ``emit(kind, message,
    severity="info", **data)`` logs and publishes an event."""

    def __init__(
        self,
        mission: Mission,
        limits: Limits,
        safety: SafetyMonitor,
        record: FlightRecord,
        state: FlightState,
        interrupts: InterruptBox,
        emit: EmitFn,
        link_of: Callable[[], VehicleLink | None],
        time_scale: float,
    ) -> None:
        self.mission = mission
        self.limits = limits
        self.safety = safety
        self.record = record
        self.state = state
        self.interrupts = interrupts
        self.emit = emit
        self._link_of = link_of
        self.time_scale = max(float(time_scale), 1e-3)
        self.model = mission.vehicle.model
        self.delta = float(mission.controller.delta)
        self.gains = mission.controller.gains
        self.u_max = np.asarray(self.model.u_max, dtype=float)
        est = mission.estimation
        #: the session's wind observer (None: ``disturbance_estimate = false``): fed by every
        #: station-keeping stream from take-off on and by the tracking loop
        #: (:class:`gcs.engine.estimation.LoopEstimator` shares it); its horizontal estimate is
        #: fed forward by the station-keeping law
        self.observer: DisturbanceObserver | None = (
            DisturbanceObserver(self.model, est.disturbance_time_constant_s)
            if est.disturbance_estimate
            else None
        )

    # ------------------------------------------------------------------ basics
    def connect(self, link: VehicleLink, timeout_s: float) -> TelemetryState:
        """Wait for the vehicle's HEARTBEAT on ``link`` (started), request the telemetry
        streams (rates in vehicle time), wait for a first full state; phase CONNECTED."""
        link.wait_heartbeat(timeout_s)
        if getattr(link, "lockstep_requested", False):
            link.engage_lockstep()
        # Telemetry rates in vehicle time: the state at >= 2/delta, the rest slower (the
        # autopilot's table: ATTITUDE before LOCAL_POSITION_NED, so that a vehicle that starts
        # a stream's schedule when it is set sends each ATTITUDE just before its position).
        fast = max(STATE_SAMPLES_PER_PERIOD / self.delta, 20.0)
        rates = link.autopilot.telemetry_rates(fast)
        results = link.request_streams(rates, timeout_wall_s=max(0.5, 1.0 / self.time_scale))
        bad = [f"{mid}: {r.result_name}" for mid, r in results.items() if not r.accepted]
        if bad:
            self.emit(
                "streams", f"SET_MESSAGE_INTERVAL not accepted for {', '.join(bad)}", "warning"
            )
        st = (
            link.autopilot.await_state(
                self,
                lambda s: (
                    s.has_state() and s.ess_wall is not None and s.sys_status_wall is not None
                ),
            )
            or link.telemetry()
        )
        self.set_phase(Phase.CONNECTED)
        self.emit(
            "connected",
            f"connected to {st.autopilot_name} vehicle {st.vehicle_sysid}/"
            f"{st.vehicle_compid}, mode {st.mode_name}, {'armed' if st.armed else 'disarmed'}",
        )
        return st

    def link(self) -> VehicleLink:
        link = self._link_of()
        if link is None or not link.telemetry().connected:
            raise SessionError("not connected to a vehicle: connect() first")
        return link

    def wall(self, vehicle_s: float, slack_s: float = 2.0) -> float:
        """Wall timeout for a link call expected to take ``vehicle_s`` s of vehicle time."""
        return vehicle_s / self.time_scale + slack_s

    def check(self, allowed: tuple[Interrupt, ...] = STOPS) -> None:
        """Take a pending interrupt (CLOSE always; ``allowed`` ones) by raising it."""
        self.state.beat()
        self.interrupts.raise_pending(allowed)

    def set_phase(self, phase: Phase) -> None:
        with self.state.lock:
            changed = phase != self.state.phase
            self.state.phase = phase
        if changed:
            self.emit("phase", f"phase: {phase.value}", phase=phase.value)

    @property
    def autopilot(self) -> Autopilot:
        """The vehicle's autopilot module (from its HEARTBEAT)."""
        return self.link().autopilot

    def in_external(self, st: TelemetryState) -> bool:
        """The vehicle's HEARTBEAT reports the external-control mode (OFFBOARD / GUIDED)."""
        return self.autopilot.in_external(st.custom_mode)

    def fail(self, message: str) -> NoReturn:
        """FlightOps: the operation could not be carried out."""
        raise SessionError(message)

    def mode(self, mode: ModeId, name: str, timeout_vehicle_s: float = 3.0) -> None:
        """Request an autopilot mode and confirm it from HEARTBEAT; SessionError if not
        confirmed. Ends any setpoint stream (the watchdog stops watching)."""
        self.end_stream()
        link = self.link()
        ok, res = link.set_mode(
            mode,
            timeout_wall_s=self.wall(timeout_vehicle_s),
            ack_timeout_wall_s=max(0.5, 1.0 / self.time_scale),
        )
        if not ok:
            st = link.telemetry()
            raise SessionError(
                f"mode {name} not confirmed (ACK {res.result_name}, vehicle reports {st.mode_name})"
            )

    set_mode = mode  # FlightOps

    def end_stream(self) -> None:
        """A setpoint stream ended (the watchdog stops watching it)."""
        with self.state.lock:
            self.state.stream_send_vehicle_ms = None

    def vehicle_time_ms(self) -> float | None:
        """The vehicle's clock (ms, latest telemetry); None before any. Any thread."""
        link = self._link_of()
        st = None if link is None else link.telemetry()
        return None if st is None or st.vehicle_time_ms is None else float(st.vehicle_time_ms)

    def stream_stopped(self, why: str) -> bool:
        """For an autopilot without a stream-loss failsafe of its own (ArduPilot GUIDED keeps
        flying the last setpoint for GUID_TIMEOUT): command its Hold now, without waiting, if
        the vehicle is armed and still in the external-control mode; an event says so. Any
        thread. Returns whether the Hold was sent (PX4: never, its failsafe acts)."""
        link = self._link_of()
        if link is None:
            return False
        ap = link.autopilot
        st = link.telemetry()
        if ap.vehicle_stream_failsafe or not st.armed or not ap.in_external(st.custom_mode):
            return False
        link.send_command_nowait(mavlink.MAV_CMD_DO_SET_MODE, ap.set_mode_params(ap.hold_mode))
        self.emit(
            "failsafe",
            f"{why}: the station commanded {ap.hold_name} ({ap.name} would fly the last setpoint "
            f"for {ap.stream_timeout_param}, then hover in {ap.external_name})",
            "critical",
        )
        return True

    def hold_mode(self, timeout_vehicle_s: float = 3.0) -> None:
        """The autopilot's Hold (PX4 AUTO.LOITER, ArduPilot BRAKE), confirmed."""
        ap = self.autopilot
        self.mode(ap.hold_mode, f"{ap.hold_name} (Hold)", timeout_vehicle_s)

    def hold(self) -> None:
        """Hold, confirmed; phase HOLD."""
        self.hold_mode()
        self.set_phase(Phase.HOLD)
        self.emit("hold", f"holding ({self.autopilot.hold_name} confirmed)")

    def prepare(self) -> Prepared:
        """The autopilot's preflight I/O (ArduPilot: GUID_TIMEOUT), with its checks."""
        return self.autopilot.prepare(self)

    def wait_until(
        self,
        pred: Callable[[TelemetryState], bool],
        budget_s: float,
        allowed: tuple[Interrupt, ...] | None = None,
    ) -> TelemetryState | None:
        """Wait until ``pred(telemetry)`` holds (returns it) or ``budget_s`` of vehicle time
        passes or the link dies (None). ``allowed``: interrupts taken while waiting (None:
        none, not even CLOSE)."""
        link = self.link()
        st0 = link.telemetry()
        start_ms = float(st0.vehicle_time_ms or 0)
        start_wall = time.monotonic()
        while True:
            if allowed is not None:
                self.check(allowed)
            else:
                self.state.beat()
            st = link.wait_for(pred, 0.05)
            if st is not None:
                return st
            st = link.telemetry()
            v = wait_verdict(
                start_vehicle_ms=start_ms,
                budget_s=budget_s,
                vehicle_ms=st.vehicle_time_ms,
                last_rx_wall=st.vehicle_time_wall,
                start_wall=start_wall,
                now_wall=link.now_wall(),
                telemetry_timeout_s=self.limits.telemetry_timeout_s,
                time_scale=self.time_scale,
            )
            if v.expired:
                return None

    def wait_for_state(
        self, pred: Callable[[TelemetryState], bool], budget_s: float, interruptible: bool = True
    ) -> TelemetryState | None:
        """FlightOps: :meth:`wait_until`, taking CLOSE/ABORT/LAND/PAUSE if ``interruptible``."""
        return self.wait_until(pred, budget_s, STOPS if interruptible else None)

    def wait_vehicle(self, seconds: float) -> None:
        """Wait ``seconds`` of vehicle time (interruptible by CLOSE, ABORT, LAND, PAUSE)."""
        start = float(self.link().telemetry().vehicle_time_ms or 0)
        self.wait_until(
            lambda s: (s.vehicle_time_ms or 0) >= start + seconds * 1000.0, seconds + 5.0, STOPS
        )

    def arm(self, preflight: PreflightReport | None) -> None:
        """The autopilot's arming (PX4: in Hold; ArduPilot: in GUIDED, retried while PreArm
        checks fail), confirmed from HEARTBEAT. Needs a passed preflight."""
        link = self.link()
        if preflight is None or not preflight.ok:
            raise SessionError("preflight has not passed: not arming")
        if link.telemetry().armed:
            self.set_phase(Phase.ARMED)
            return
        st_ground = link.telemetry()
        link.autopilot.arm(self)
        st = link.telemetry()
        st = st if st.has_state() else st_ground
        if st.has_state():  # heights are measured from the estimate's ground (gcs.safety)
            gz = self.safety.record_ground(float(st.state_enu()[2]))
            self.emit("ground", f"ground reference: the estimate's height at arming, "
                      f"z = {gz:.2f} m (geofence heights are measured from it)")
        self.set_phase(Phase.ARMED)

    # ------------------------------------------------------------------ setpoint streams
    def wait_state(self, after_ms: float) -> TelemetryState | None:
        """LOCAL_POSITION_NED at or after vehicle time ``after_ms``; None after a short wall
        wait (``telemetry_timeout_s`` scaled: the caller decides, by vehicle time, if lost)."""
        timeout = max(self.limits.telemetry_timeout_s / self.time_scale, 0.05)
        return self.link().wait_position(after_ms, timeout)

    def station_keep_u(
        self,
        x: np.ndarray,
        target: np.ndarray,
        max_speed_z: float | None = None,
        wind: np.ndarray | None = None,
    ) -> np.ndarray:
        """Position-hold law (paper frame): world P-control to ``target`` [x, y, z, psi]
        (kp = :data:`STATION_KEEP_KP` 1/s) minus the horizontal part of ``wind`` (ENU m/s, the
        observer's estimate: the velocity loop regulates air-relative velocity, ground velocity
        = command + wind, so without it a steady wind w leaves the vehicle w / kp downwind),
        rotated to body FLU by yaw, yaw
        P-control; saturated to u_max (and the climb speed)."""
        kp, kpsi = STATION_KEEP_KP, 1.5
        v_world = kp * (target[0:3] - x[0:3])
        if wind is not None:
            # the loop flies air-relative: ground velocity = command + wind; so command - wind
            v_world[0:2] -= np.asarray(wind, dtype=float)[0:2]
        if max_speed_z is not None:
            v_world[2] = float(np.clip(v_world[2], -max_speed_z, max_speed_z))
        v_body = frames.world_to_body_enu(v_world, float(x[3]))
        r = kpsi * float(frames.wrap_angle(target[3] - x[3]))
        return saturate(np.array([v_body[0], v_body[1], v_body[2], r]), self.u_max)

    def fallback_u(self, x: np.ndarray, t_ref: float) -> np.ndarray:
        """The certified fallback: saturated h(x) against the reference at ``t_ref``."""
        ref = self.mission.reference.sample(t_ref)
        return saturate(auxiliary_law(x, ref, self.model, self.gains), self.u_max)

    def send_gated(
        self,
        u: np.ndarray,
        st: TelemetryState,
        x: np.ndarray,
        ref_eta: np.ndarray | None,
        t: float | None,
        **kw: Any,
    ) -> tuple[GateDecision, float, float]:
        """Gate ``u`` at state ``x`` and send what passes; returns (decision, vehicle-time
        age, wall age) of the state."""
        link = self.link()
        age_v, age_w = st.state_age(link.now_wall())
        kw.setdefault("landed_state", st.landed_state)
        # lockstep: the world waits for this station, so wall time says nothing of the state's
        # age (a starved station saw 1.1 s between a state and its barrier's reply, and did
        # not send); the dead vehicle is the link's own rule (link lost)
        gate_w = age_v if getattr(link, "lockstep", False) else age_w
        dec = self.safety.gate(
            u, x=x, ref_eta=ref_eta, t=t, age_vehicle_s=age_v, age_wall_s=gate_w, **kw
        )
        for ev in dec.events:
            self.emit(EventKind.of_safety(ev.kind), ev.message, ev.severity, action=ev.action)
        if dec.u is not None:
            link.send_body_velocity_setpoint(dec.u)
            with self.state.lock:
                self.state.last_u_sent = np.asarray(dec.u, dtype=float)
                self.state.stream_send_vehicle_ms = float(
                    link.telemetry().vehicle_time_ms or st.lpn_time_ms or 0
                )
        return dec, age_v, age_w

    def stream_simple(
        self,
        target_fn: Callable[[np.ndarray], np.ndarray],
        until: Callable[[TelemetryState, np.ndarray, float], bool],
        max_vehicle_s: float,
        what: str,
        max_speed_z: float | None = None,
        require_offboard: bool = False,
    ) -> None:
        """Station-keeping stream (one setpoint per delta of vehicle time) until ``until``
        holds or ``max_vehicle_s`` of vehicle time passes; each setpoint from that period's
        telemetry. ``require_offboard``: stop (SessionError) if the vehicle leaves the
        external-control mode. Telemetry lost (:mod:`gcs.engine.clock` rule): SessionError,
        the stream stops. The stream ends with this call (the watchdog stops watching).

        The session's :attr:`observer` (if on) is fed each state with the setpoint sent at the
        previous one while the vehicle flies them (external-control mode; the interval before
        the stream's first such state is unknown: not used) and its horizontal estimate is fed
        forward (:meth:`station_keep_u`)."""
        try:
            link = self.link()
            st0 = link.telemetry()
            start_ms = float(st0.lpn_time_ms or 0)
            next_ms = start_ms
            start_wall = time.monotonic()
            obs = self.observer
            if obs is not None:
                obs.reset(obs.estimate)  # keep the estimate, forget the interval (e.g. a Hold)
            u_prev = np.zeros(4)
            while True:
                self.check()
                st = self.wait_state(next_ms)
                if st is None:
                    cur = link.telemetry()
                    v = wait_verdict(
                        start_vehicle_ms=start_ms,
                        budget_s=max_vehicle_s + 1.0,
                        vehicle_ms=cur.vehicle_time_ms,
                        last_rx_wall=cur.vehicle_time_wall,
                        start_wall=start_wall,
                        now_wall=link.now_wall(),
                        telemetry_timeout_s=self.limits.telemetry_timeout_s,
                        time_scale=self.time_scale,
                    )
                    if v.expired:
                        raise SessionError(
                            f"{what}: telemetry lost ({v.why}); the vehicle's failsafe is in charge"
                        )
                    continue
                if require_offboard and not self.in_external(st):
                    raise SessionError(
                        f"{what}: vehicle left {self.autopilot.external_name} (now {st.mode_name})"
                    )
                x = st.state_enu()
                wind = None
                if obs is not None:
                    if self.in_external(st):
                        wind = obs.update(st.lpn_time_ms / 1000.0, x, u_prev)
                    else:  # setpoints not flown (e.g. PX4's pre-stream in Hold): nothing to learn
                        obs.reset(obs.estimate)
                        wind = obs.estimate
                    with self.state.lock:
                        self.state.wind_estimate = wind
                elapsed = (st.lpn_time_ms - start_ms) / 1000.0
                if until(st, x, elapsed):
                    return
                if elapsed > max_vehicle_s:
                    raise SessionError(
                        f"{what}: not done after {max_vehicle_s:.0f} s (vehicle time)"
                    )
                u = self.station_keep_u(x, target_fn(x), max_speed_z, wind)
                dec, _, _ = self.send_gated(u, st, x, None, st.lpn_time_ms / 1000.0)
                if dec.action != GateAction.CONTINUE:
                    raise Interrupted(Interrupt.for_limit(dec.action))
                if dec.u is not None:
                    u_prev = np.asarray(dec.u, dtype=float)
                next_ms = st.lpn_time_ms + 0.75 * self.delta * 1000.0  # telemetry at >= 2/delta
        finally:
            self.end_stream()

    def stream(
        self,
        target_fn: Callable[[np.ndarray], np.ndarray],
        until: Callable[[TelemetryState, np.ndarray, float], bool],
        max_vehicle_s: float,
        what: str,
        max_speed_z: float | None = None,
        require_external: bool = False,
    ) -> None:
        """FlightOps: :meth:`stream_simple`."""
        self.stream_simple(target_fn, until, max_vehicle_s, what, max_speed_z, require_external)

    def enter_offboard(self, target_fn: Callable[[np.ndarray], np.ndarray]) -> None:
        """The autopilot's external-control entry (PX4: >= 1 s of station-keeping setpoints,
        then OFFBOARD while streaming; ArduPilot: GUIDED), confirmed from HEARTBEAT."""
        self.set_phase(Phase.PRESTREAM)
        self.autopilot.enter_external(self, target_fn)

    # ------------------------------------------------------------------ procedures
    def takeoff(self, altitude: float | None = None) -> None:
        """The autopilot's lift-off, then a station-keeping climb to the mission's take-off
        altitude (or ``altitude`` m: where the whole-flight plan leaves a blocked column
        sideways), turning to the reference's initial heading (the state Theorem 1 is checked
        at in preflight), then Hold."""
        st = self.link().telemetry()
        if not st.armed:
            raise SessionError("not armed: arm() first")
        x = st.state_enu()
        alt = float(self.mission.vehicle.takeoff_altitude if altitude is None else altitude)
        psi0 = float(self.mission.reference.sample(0.0).eta[3])
        psi_t = float(x[3] + frames.wrap_angle(psi0 - x[3]))
        target = np.array([x[0], x[1], alt, psi_t])
        ground = np.array([x[0], x[1], x[2], x[3]])
        self.set_phase(Phase.TAKEOFF)
        speed = float(self.mission.vehicle.takeoff_speed)
        # on the ground: PX4 enters OFFBOARD holding still; ArduPilot takes off by command
        self.autopilot.lift_off(self, TakeoffPlan(ground, alt, speed))
        self.set_phase(Phase.TAKEOFF)
        budget = alt / speed + 15.0

        settle = ClimbSettled(alt, psi_t)

        def reached(_s: TelemetryState, xx: np.ndarray, elapsed: float) -> bool:
            return settle.update(elapsed, xx)

        self.stream_simple(
            lambda _x: target, reached, budget, "take-off climb", speed, require_offboard=True
        )
        if self.observer is not None:
            # the climb is shaped by the autopilot (PX4 MPC_TKO_RAMP_T ramps the climb command),
            # which the model does not know: the vertical part learnt there is not wind
            self.observer.reset(self.observer.estimate * np.array([1.0, 1.0, 0.0]))
        self.hold_mode()
        self.set_phase(Phase.READY)
        if settle.short_m is not None:
            self.emit(
                "takeoff_short",
                f"take-off settled {abs(settle.short_m):.2f} m "
                f"{'below' if settle.short_m < 0 else 'above'} its {alt:.2f} m target (a "
                "biased height estimate or a steady vertical wind); flying on from there",
                "warning",
            )
        self.emit("takeoff", f"take-off complete at {alt:.2f} m; holding")

    def vehicle_landing(self) -> bool:
        """The armed vehicle is in its autopilot's land mode already (its own failsafe's
        landing, or a pilot's): the station neither overrides it nor commands it again."""
        st = self.link().telemetry()
        return bool(st.armed) and self.autopilot.in_mode(st.custom_mode, self.autopilot.land_mode)

    def land(self) -> None:
        """The autopilot's land mode (PX4 AUTO.LAND, ArduPilot LAND), wait (vehicle time) until
        on the ground (EXTENDED_SYS_STATE), then disarmed (asks if the vehicle did not disarm
        itself: PX4 COM_DISARM_LAND, ArduPilot DISARM_DELAY). Already landed and disarmed:
        nothing to do."""
        link = self.link()
        if landed_disarmed(link.telemetry()):
            self.set_phase(Phase.LANDED)
            return
        self.set_phase(Phase.LANDING)
        ap = self.autopilot
        try:
            if self.vehicle_landing():  # its own failsafe (or a pilot) lands it: not re-sent
                self.emit("landing", f"the vehicle is already in {ap.land_name}: its landing "
                          "is left alone and waited for")
            else:
                self.mode(ap.land_mode, ap.land_name)
        except SessionError as exc:
            # a lossy link may lose the ACK and every HEARTBEAT of a short landing: a vehicle
            # that reports itself landing or down took the mode (PX4 is back in Hold once it
            # has disarmed); anything else is the failure
            st = link.telemetry()
            down = (mavlink.MAV_LANDED_STATE_LANDING, mavlink.MAV_LANDED_STATE_ON_GROUND)
            if st.landed_state not in down:
                raise
            where = "landing" if st.landed_state == down[0] else "on the ground"
            self.emit("land_unconfirmed",
                      f"{exc}; the vehicle reports {where}, so the landing goes on", "warning")
        st0 = link.telemetry()
        alt = st0.state_enu()[2] if st0.has_state() else 5.0
        budget = max(alt, 0.0) / max(self.mission.vehicle.land_speed, 0.1) + 20.0
        st = self.wait_until(lambda s: s.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, budget)
        if st is None:
            raise SessionError(f"not landed after {budget:.0f} s (vehicle time)")
        if self.wait_until(lambda s: not s.armed, 5.0) is None:
            ok, res = link.arm(False, timeout_wall_s=self.wall(3.0))
            if not ok:
                raise SessionError(f"landed but still armed (disarm ACK {res.result_name})")
        self.set_phase(Phase.LANDED)
        self.emit("landed", "landed and disarmed")
