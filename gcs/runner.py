"""Offboard runner: :class:`FlightSession` (operator commands on a control thread, thread-safe
snapshots, an event queue) and the headless :func:`run_mission` that drives it end to end.

Design points:

* Threads, not asyncio: the link has a receive thread and a heartbeat thread; the session has
  one control thread that runs every operator command (a job queue) and, inside
  ``start_mission``, the NMPC loop. A UI (Textual) calls the methods from its own loop/workers
  and reads :meth:`FlightSession.snapshot` and :attr:`FlightSession.events`.
* The loop is clocked by vehicle time: it waits for LOCAL_POSITION_NED whose ``time_boot_ms``
  is at least ``delta`` past the previous step's state, so a vehicle running ``--speed K``
  faster than real time is controlled at its own ``delta``.
* Setpoints come only from the control loop, one per step, computed from that step's fresh
  telemetry, and pass the safety gate (:mod:`gcs.safety`). Nothing ever re-sends an old
  setpoint: if the loop stalls, dies or its telemetry goes stale, the stream stops and the
  vehicle's own offboard-loss failsafe (PX4: COM_OF_LOSS_T, then COM_OBL_RC_ACT) takes over.
  A "keep-alive" re-sender would keep a vehicle flying on a command computed for a state that
  no longer exists; stopping is the safe failure.
* Reference time t = 0 at the confirmed OFFBOARD start (vehicle time).
* Take-off is an offboard climb (Hold -> arm -> ~1 s of setpoints -> OFFBOARD -> climb on
  LOCAL_POSITION_NED altitude -> Hold), the sequence that works on PX4 from the ground.

Frames: paper frame (ENU/FLU) here; MAVLink conversions only via ``controller.frames`` (the
link calls them).
"""

from __future__ import annotations

import contextlib
import math
import queue
import sys
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from datetime import UTC, datetime
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from controller import frames
from controller.lyapunov import auxiliary_law, lyapunov_value, saturate
from gcs.link import (
    MODE_HOLD,
    MODE_LAND,
    MODE_OFFBOARD,
    LinkError,
    TelemetryState,
    VehicleLink,
    mavlink,
    px4_custom_mode,
)
from gcs.record import FlightRecord, StepRow, default_run_dir
from gcs.safety import Limits, SafetyMonitor

#: LOCAL_POSITION_NED / ATTITUDE samples requested per control period (rate = this / delta,
#: vehicle time). 2, not 1: a lost or late sample is then covered by the next one within the
#: same period instead of costing a whole period (measured: 1 would cut the GCS receive
#: thread's CPU by ~40 % and the mock's by ~10 %, at that price).
STATE_SAMPLES_PER_PERIOD = 2.0


class Phase(str, Enum):  # noqa: UP042 - str mixin: phase.value compares with plain strings
    """Mission phase as a UI shows it."""

    IDLE = "idle"
    CONNECTED = "connected"
    PREFLIGHT_OK = "preflight ok"
    ARMED = "armed"
    TAKEOFF = "takeoff"
    READY = "ready"  # airborne, holding, waiting for start_mission
    PRESTREAM = "prestream"
    TRACKING = "tracking"
    PAUSED = "paused"
    HOLD = "hold"
    LANDING = "landing"
    LANDED = "landed"
    ABORTED = "aborted"
    FAILED = "failed"
    CLOSED = "closed"


class SessionError(RuntimeError):
    """An operator command could not be carried out; the message says why (one line)."""


class _Interrupt(Exception):
    def __init__(self, kind: str) -> None:
        super().__init__(kind)
        self.kind = kind


@dataclass(frozen=True)
class SessionEvent:
    """One event for the UI: kind, message, severity (info|warning|critical), vehicle time."""

    kind: str
    message: str
    severity: str = "info"
    t_vehicle_s: float | None = None
    wall_utc: str = ""
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class PreflightCheck:
    name: str
    ok: bool
    detail: str
    blocking: bool = True


@dataclass(frozen=True)
class PreflightReport:
    """Preflight result: ``ok`` when every blocking check passed. The Theorem 1 figures are
    reported, never blocking (when unmet the paper's guarantee does not hold)."""

    ok: bool
    checks: tuple[PreflightCheck, ...]
    theorem_margin: float | None
    theorem_satisfied: bool | None
    theorem_terms: dict[str, float]
    theorem_note: str
    x0: list[float]

    def lines(self) -> list[str]:
        out = [
            f"[{'ok' if c.ok else ('FAIL' if c.blocking else 'warn')}] {c.name}: {c.detail}"
            for c in self.checks
        ]
        out.append(self.theorem_note)
        return out


@dataclass(frozen=True)
class SessionSnapshot:
    """Everything a UI shows, consistent at one instant (paper frame, vehicle time s)."""

    phase: str
    link_status: str  # "disconnected" | "connected" | "lost"
    heartbeat_age_s: float | None  # wall s
    autopilot: str
    mode: str
    armed: bool
    landed_state: str
    battery_voltage_v: float | None
    battery_remaining_pct: int | None
    position_enu: list[float] | None
    velocity_body: list[float] | None  # u, v, w (FLU m/s)
    yaw_rad: float | None
    yaw_rate_rad_s: float | None
    vehicle_time_s: float | None
    progress: float  # 0..1 of the tracking time
    elapsed_s: float  # reference time so far
    remaining_s: float
    last_step: Any | None  # controller.nmpc.StepRecord (predicted_states etc.)
    last_u_sent: list[float] | None
    solve_ms_median: float | None
    solve_ms_p99: float | None
    fallbacks: int
    V: float | None
    margin: float | None
    safety_counts: dict[str, int]
    missed_periods: int
    steps: int
    setpoints_sent: int
    run_dir: str | None
    result: str | None
    reason: str


@dataclass(frozen=True)
class RunResult:
    """Outcome of :func:`run_mission`."""

    result: str  # completed | aborted | failed
    reason: str
    run_dir: Path
    summary: dict[str, Any]
    preflight: PreflightReport | None
    within_limits: bool

    @property
    def exit_code(self) -> int:
        return 0 if self.result == "completed" and self.within_limits else 1


def _unhealthy(st: TelemetryState) -> int:
    """SYS_STATUS sensor bits present+enabled but not healthy."""
    return (st.sensors_present & st.sensors_enabled) & ~st.sensors_health


def _utc() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


class FlightSession:
    """One flight of one mission over one MAVLink connection.

    Operator commands (each runs on the control thread; the calling thread waits for it,
    with a timeout): :meth:`connect`, :meth:`preflight`, :meth:`arm`, :meth:`takeoff`,
    :meth:`start_mission`, :meth:`land`, :meth:`close`. :meth:`pause`, :meth:`resume` and
    :meth:`abort` never wait: they interrupt whatever the control thread is doing within one
    control period. ``time_scale`` is the vehicle's speed factor (``--speed K``): wall-clock
    guards are divided by it.
    """

    def __init__(
        self,
        mission: Any,
        connect_url: str,
        out_dir: str | Path | None = None,
        *,
        signing_key: bytes | None = None,
        time_scale: float = 1.0,
        on_event: Callable[[SessionEvent], None] | None = None,
        controller_factory: Callable[[Any], Any] | None = None,
        connect_timeout_s: float = 15.0,
    ) -> None:
        self.mission = mission
        self.connect_url = connect_url
        self.time_scale = max(float(time_scale), 1e-3)
        self.run_dir = Path(out_dir) if out_dir is not None else default_run_dir(mission.name)
        self.record = FlightRecord(self.run_dir, mission)
        self._signing_key = signing_key
        self._on_event = on_event
        self._controller_factory = controller_factory
        self.connect_timeout_s = connect_timeout_s
        self.events: queue.Queue[SessionEvent] = queue.Queue()
        self.model = mission.vehicle.model
        self.config = mission.controller
        self.delta = float(self.config.delta)
        self.gains = self.config.gains
        self.u_max = np.asarray(self.model.u_max, dtype=float)
        self.limits = Limits.from_mission(mission.safety, self.u_max)
        self.safety = SafetyMonitor(self.limits, self.time_scale)
        self.link: VehicleLink | None = None
        self.controller: Any = None
        self._lock = threading.RLock()
        self._jobs: queue.Queue[tuple[Callable[[], Any], Future] | None] = queue.Queue()
        self._busy = threading.Event()
        self._interrupts: list[str] = []
        self._phase = Phase.IDLE
        self._preflight: PreflightReport | None = None
        self._last_step: Any = None
        self._last_u_sent: np.ndarray | None = None
        self._solve_ms: list[float] = []
        self._steps = 0
        self._missed_periods = 0
        self._t_ref = 0.0
        self._t_offset_s = 0.0  # vehicle time (s) of reference t = 0 (moves on pause)
        self._paused_at: float | None = None
        self._result: str | None = None
        self._reason = ""
        self._tracking_done = False
        self._hover_target: np.ndarray | None = None  # [x, y, z, psi] for station keeping
        self._closed = False
        self.theorem_at_start: Any = None  # Theorem1Result at the measured t = 0 state
        # The control thread shares the GIL with the receive thread: hand it over quickly.
        if sys.getswitchinterval() > 0.001:
            sys.setswitchinterval(0.001)
        self._thread = threading.Thread(target=self._control_loop, name="gcs-control", daemon=True)
        self._thread.start()

    # ================================================================== plumbing
    def _control_loop(self) -> None:
        while True:
            item = self._jobs.get()
            if item is None:
                return
            fn, fut = item
            if not fut.set_running_or_notify_cancel():
                continue
            self._busy.set()
            with self._lock:  # pause/resume aimed at an earlier job do not carry over
                self._interrupts = [k for k in self._interrupts if k not in ("pause", "resume")]
            try:
                fut.set_result(fn())
            except BaseException as exc:  # hand every failure to the caller
                fut.set_exception(exc)
            finally:
                self._busy.clear()

    def submit(self, fn: Callable[[], Any]) -> Future:
        """Run ``fn`` on the control thread; returns its Future (for non-blocking UIs)."""
        fut: Future = Future()
        if self._closed:
            fut.set_exception(SessionError("session is closed"))
            return fut
        self._jobs.put((fn, fut))
        return fut

    def _call(self, fn: Callable[[], Any], timeout_s: float | None) -> Any:
        fut = self.submit(fn)
        try:
            return fut.result(timeout=timeout_s)
        except TimeoutError:
            raise SessionError(
                f"{getattr(fn, '__name__', 'command')} timed out after {timeout_s} s"
            ) from None

    def _emit(self, kind: str, message: str, severity: str = "info", **data: Any) -> None:
        t = self._vehicle_time_s()
        ev = SessionEvent(kind, message, severity, t, _utc(), data)
        self.record.log_event(kind, message, t, severity=severity, **data)
        self.events.put(ev)
        if self._on_event is not None:
            with contextlib.suppress(Exception):  # a UI callback must not kill the loop
                self._on_event(ev)

    def _on_link_event(self, kind: str, message: str, data: dict[str, Any]) -> None:
        severity = "info"
        if kind == "link_lost":
            severity = "critical"
            self.safety.record_external("link_lost", "critical", message, self._vehicle_time_s())
        elif kind == "statustext":
            sev = int(data.get("severity", 6))
            severity = "critical" if sev <= 2 else ("warning" if sev <= 4 else "info")
        self._emit(kind, message, severity, **data)

    def _set_phase(self, phase: Phase) -> None:
        with self._lock:
            changed = phase != self._phase
            self._phase = phase
        if changed:
            self._emit("phase", f"phase: {phase.value}", phase=phase.value)

    def _vehicle_time_s(self) -> float | None:
        if self.link is None:
            return None
        st = self.link.telemetry()
        return None if st.vehicle_time_ms is None else st.vehicle_time_ms / 1000.0

    def _require_link(self) -> VehicleLink:
        if self.link is None or not self.link.telemetry().connected:
            raise SessionError("not connected to a vehicle: connect() first")
        return self.link

    def _wall(self, vehicle_s: float, slack_s: float = 2.0) -> float:
        """Wall-clock guard for a wait of ``vehicle_s`` seconds of vehicle time."""
        return vehicle_s / self.time_scale + slack_s

    def _check_interrupts(self, allowed: tuple[str, ...] = ("abort", "land", "pause")) -> None:
        with self._lock:
            for kind in ("close", *allowed):
                if kind in self._interrupts:
                    self._interrupts.remove(kind)
                    raise _Interrupt(kind)

    # ================================================================== commands
    def connect(self, timeout_s: float | None = None) -> TelemetryState:
        """Open the link, wait for the vehicle's HEARTBEAT, request the telemetry streams."""
        return self._call(
            lambda: self._do_connect(timeout_s or self.connect_timeout_s),
            (timeout_s or self.connect_timeout_s) + 30.0,
        )

    def preflight(self) -> PreflightReport:
        """Checks (mission, link, landed, disarmed, healthy), builds the NMPC, Theorem 1."""
        return self._call(self._do_preflight, 600.0)

    def arm(self) -> None:
        """Hold mode, then arm (confirmed from HEARTBEAT). Needs a passed preflight."""
        self._call(self._guarded(self._do_arm), 30.0)

    def takeoff(self) -> None:
        """Offboard climb to the mission's take-off altitude, then Hold."""
        alt = self.mission.vehicle.takeoff_altitude
        budget = alt / self.mission.vehicle.takeoff_speed + 30.0
        self._call(self._guarded(self._do_takeoff), self._wall(budget, 30.0))

    def start_mission(self) -> str:
        """Pre-stream, OFFBOARD, track the reference for the planned time, then Hold for
        ``hold_s``. Returns the result so far ('completed' when tracking ended normally)."""
        budget = self.mission.plan.track_duration_s + self.mission.plan.hold_s + 60.0
        return self._call(
            self._guarded(self._do_mission, raise_after=False), self._wall(budget, 60.0) + 3600.0
        )

    def land(self) -> None:
        """AUTO.LAND and wait until landed and disarmed (interrupts a running mission)."""
        if self._busy.is_set():
            self._request("land")
            return
        self._call(self._guarded(self._do_land), self._wall(120.0, 30.0))

    def pause(self) -> None:
        """Hold now (AUTO.LOITER). During a mission the mission clock stops until
        :meth:`resume`; otherwise the vehicle is just put in Hold. Never waits."""
        if self._busy.is_set():
            self._request("pause")
        else:
            self.submit(self._guarded(self._do_hold))

    def resume(self) -> None:
        """Continue a paused mission (setpoints ~1 s, OFFBOARD, tracking from where it paused)."""
        if self._busy.is_set():
            self._request("resume")
        else:
            self._emit("resume", "nothing to resume: no mission is paused", "warning")

    def abort(self) -> None:
        """Immediate Hold, then land. Never waits."""
        self._emit("operator_abort", "operator abort: hold, then land", "critical")
        self.safety.record_external(
            "operator_abort", "critical", "operator abort", self._vehicle_time_s(), "hold"
        )
        if self._busy.is_set():
            self._request("abort")
        else:
            self.submit(self._guarded(self._do_abort))

    def close(self) -> None:
        """Stop the control thread and the link; closes the record (summary kept as written)."""
        if self._closed:
            return
        self._closed = True
        self._request("close")  # a running job stops; the setpoint stream stops with it
        self._jobs.put(None)
        self._thread.join(timeout=5.0)
        if self.link is not None:
            self.link.close()
        self.record.close()
        with self._lock:
            self._phase = Phase.CLOSED

    def _request(self, kind: str) -> None:
        with self._lock:
            if kind not in self._interrupts:
                self._interrupts.append(kind)

    def _guarded(self, fn: Callable[[], Any], raise_after: bool = True) -> Callable[[], Any]:
        """Run ``fn``; an interrupt inside it (operator abort/land/pause, a safety limit,
        telemetry loss) is handled here. Then, with ``raise_after``, a SessionError tells the
        caller the command did not complete; otherwise the outcome string is returned."""

        def run() -> Any:
            try:
                return fn()
            except _Interrupt as it:
                outcome = self._handle_interrupt(it.kind)
                if raise_after:
                    raise SessionError(
                        f"{getattr(fn, '__name__', 'command').removeprefix('_do_')} interrupted: "
                        f"{self._reason or it.kind} ({outcome})"
                    ) from None
                return outcome

        run.__name__ = getattr(fn, "__name__", "command")
        return run

    def _handle_interrupt(self, kind: str) -> str:
        """Carry out an interrupt; returns the outcome ('aborted', 'landed', 'paused', ...)."""
        trip = self.safety.tripped
        if trip is not None and not self._reason:
            self._reason = trip.message
        if kind == "close":
            self._emit("closed", "session closed: setpoint stream stopped", "warning")
            return "closed"
        if kind == "abort":
            self._reason = self._reason or "operator abort"
            self._do_abort()
            return "aborted"
        if kind in ("land", "limit_land"):
            if kind == "land":
                self._reason = self._reason or "operator land"
            self._do_land()
            return "aborted"
        if kind in ("pause", "limit_hold"):
            self._mode(MODE_HOLD, "AUTO.LOITER (Hold)")
            self._set_phase(Phase.HOLD)
            return "paused" if kind == "pause" else "aborted"
        if kind == "left_offboard":
            self._set_phase(Phase.HOLD)
            return "aborted"
        if kind == "telemetry_lost":
            self._reason = self._reason or "telemetry lost: the vehicle's failsafe took over"
            try:
                if self.limits.abort_action == "land":
                    self._do_land()
                else:
                    self._mode(MODE_HOLD, "AUTO.LOITER (Hold)")
            except SessionError as exc:
                self._emit(
                    "failsafe",
                    f"cannot command the vehicle ({exc}); its own failsafe is in charge",
                    "critical",
                )
            return "aborted"
        return kind

    # ================================================================== snapshot
    def snapshot(self) -> SessionSnapshot:
        """A consistent view for a UI (cheap; call it at any rate from any thread)."""
        st = self.link.telemetry() if self.link is not None else TelemetryState()
        now = time.monotonic()
        with self._lock:
            solve = list(self._solve_ms)
            step = self._last_step
            dur = float(self.mission.plan.track_duration_s)
            t_ref = self._t_ref
            phase, result, reason = self._phase.value, self._result, self._reason
            u_sent = None if self._last_u_sent is None else self._last_u_sent.tolist()
            steps, missed = self._steps, self._missed_periods
        pos = vel = None
        yaw = yaw_rate = None
        if st.has_state():
            x = st.state_enu()
            pos, vel, yaw, yaw_rate = x[0:3].tolist(), x[4:7].tolist(), float(x[3]), float(x[7])
        link_status = (
            "disconnected" if not st.connected else ("lost" if st.link_lost else "connected")
        )
        return SessionSnapshot(
            phase=phase,
            link_status=link_status,
            heartbeat_age_s=None if st.heartbeat_wall is None else now - st.heartbeat_wall,
            autopilot=st.autopilot_name,
            mode=st.mode_name,
            armed=st.armed,
            landed_state=st.landed_state_name,
            battery_voltage_v=st.battery_voltage_v,
            battery_remaining_pct=st.battery_remaining_pct,
            position_enu=pos,
            velocity_body=vel,
            yaw_rad=yaw,
            yaw_rate_rad_s=yaw_rate,
            vehicle_time_s=None if st.vehicle_time_ms is None else st.vehicle_time_ms / 1000.0,
            progress=min(1.0, max(0.0, t_ref / dur)) if dur > 0 else 0.0,
            elapsed_s=t_ref,
            remaining_s=max(0.0, dur - t_ref),
            last_step=step,
            last_u_sent=u_sent,
            solve_ms_median=float(np.median(solve)) if solve else None,
            solve_ms_p99=float(np.percentile(solve, 99)) if solve else None,
            fallbacks=self.safety.fallbacks,
            V=None if step is None else float(step.V),
            margin=None if step is None else float(step.margin),
            safety_counts=dict(self.safety.counts),
            missed_periods=missed,
            steps=steps,
            setpoints_sent=0 if self.link is None else self.link.sent_setpoints,
            run_dir=str(self.run_dir),
            result=result,
            reason=reason,
        )

    # ================================================================== jobs
    def _do_connect(self, timeout_s: float) -> TelemetryState:
        if self.link is None:
            self.link = VehicleLink(
                self.connect_url,
                signing_key=self._signing_key,
                tlog_path=self.record.tlog_path,
                time_scale=self.time_scale,
                on_event=self._on_link_event,
            )
            self.link.start()
        link = self.link
        st = link.wait_heartbeat(timeout_s)
        # Telemetry rates in vehicle time: the state at >= 2/delta, the rest slower. ATTITUDE
        # is requested first: a vehicle that starts a stream's schedule when it is set (the
        # mock does) then sends each ATTITUDE just before its LOCAL_POSITION_NED, so the state
        # the loop wakes on is not paired with an attitude one sample older.
        fast = max(STATE_SAMPLES_PER_PERIOD / self.delta, 20.0)
        rates = {
            mavlink.MAVLINK_MSG_ID_ATTITUDE: fast,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: fast,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: 2.0,
            # high-rate streams this GCS does not use (PX4's onboard link sends them at 50 Hz):
            # slowed down so the receive thread stays cheap
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 1.0,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 2.0,
            mavlink.MAVLINK_MSG_ID_VFR_HUD: 1.0,
            mavlink.MAVLINK_MSG_ID_ALTITUDE: 1.0,
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
        }
        results = link.request_streams(rates, timeout_wall_s=max(0.5, 1.0 / self.time_scale))
        bad = [f"{mid}: {r.result_name}" for mid, r in results.items() if not r.accepted]
        if bad:
            self._emit(
                "streams", f"SET_MESSAGE_INTERVAL not accepted for {', '.join(bad)}", "warning"
            )
        st = (
            link.wait_for(
                lambda s: (
                    s.has_state() and s.ess_wall is not None and s.sys_status_wall is not None
                ),
                self._wall(3.0, 5.0),
            )
            or link.telemetry()
        )
        self._set_phase(Phase.CONNECTED)
        self._emit(
            "connected",
            f"connected to {st.autopilot_name} vehicle {st.vehicle_sysid}/"
            f"{st.vehicle_compid}, mode {st.mode_name}, {'armed' if st.armed else 'disarmed'}",
        )
        return st

    def _build_controller(self) -> Any:
        if self.controller is None:
            if self._controller_factory is not None:
                self.controller = self._controller_factory(self.mission)
            else:
                from controller.nmpc import NmpcController

                self.controller = NmpcController(
                    self.model, self.config, list(self.mission.obstacles)
                )
        return self.controller

    def _do_preflight(self) -> PreflightReport:
        checks: list[PreflightCheck] = [
            PreflightCheck("mission", True, f"{self.mission.name} valid ({self.mission.path})")
        ]
        link = self.link
        st = link.telemetry() if link is not None else TelemetryState()
        hb_fresh = st.connected and not st.link_lost
        checks.append(
            PreflightCheck(
                "link",
                hb_fresh,
                f"{st.autopilot_name}, mode {st.mode_name}"
                if st.connected
                else "no vehicle heartbeat",
            )
        )
        checks.append(
            PreflightCheck(
                "autopilot",
                st.autopilot == mavlink.MAV_AUTOPILOT_PX4,
                f"{st.autopilot_name} (modes are PX4's)",
                blocking=False,
            )
        )
        age_v, age_w = st.state_age(time.monotonic())
        fresh = not self.safety.is_stale(age_v, age_w)
        checks.append(
            PreflightCheck(
                "telemetry",
                st.has_state() and fresh,
                "LOCAL_POSITION_NED + ATTITUDE fresh"
                if st.has_state() and fresh
                else f"state missing or stale (age {age_v:.2f} s vehicle, {age_w:.2f} s wall)",
            )
        )
        checks.append(
            PreflightCheck(
                "landed",
                st.ess_wall is not None and st.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
                f"landed state {st.landed_state_name}"
                if st.ess_wall is not None
                else "no EXTENDED_SYS_STATE",
            )
        )
        checks.append(
            PreflightCheck("disarmed", not st.armed, "armed!" if st.armed else "disarmed")
        )
        checks.append(
            PreflightCheck(
                "health",
                st.sys_status_wall is not None and st.sensors_healthy,
                "SYS_STATUS sensors healthy"
                if st.sys_status_wall is not None and st.sensors_healthy
                else (
                    "no SYS_STATUS"
                    if st.sys_status_wall is None
                    else f"unhealthy sensors 0x{_unhealthy(st):x}"
                ),
            )
        )
        if st.battery_remaining_pct is not None:
            checks.append(
                PreflightCheck(
                    "battery", st.battery_remaining_pct >= 20, f"{st.battery_remaining_pct} %"
                )
            )
        # controller
        try:
            t0 = time.monotonic()
            self._build_controller()
            checks.append(
                PreflightCheck("controller", True, f"NMPC ready ({time.monotonic() - t0:.1f} s)")
            )
        except Exception as exc:
            checks.append(PreflightCheck("controller", False, f"NMPC build failed: {exc}"))
        # Theorem 1 at the predicted OFFBOARD start state
        margin = None
        satisfied = None
        terms: dict[str, float] = {}
        x0 = np.zeros(8)
        try:
            from gcs.check_cmd import mission_numbers

            ref0 = self.mission.reference.sample(0.0)
            p = st.state_enu()[0:3] if st.has_state() else np.zeros(3)
            x0 = np.array(
                [p[0], p[1], self.mission.vehicle.takeoff_altitude, ref0.eta[3], 0, 0, 0, 0]
            )
            nums = mission_numbers(self.mission, x0)
            res = nums.theorem
            margin, satisfied, terms = float(res.margin), bool(res.satisfied), dict(res.terms)
            if satisfied:
                note = f"Theorem 1 holds at the start state: margin {margin:+.3f}"
            else:
                note = (
                    f"Theorem 1 NOT met at the start state (margin {margin:+.3f}): the paper's "
                    "recursive-feasibility guarantee does not hold for this flight; flying anyway"
                )
        except Exception as exc:
            note = f"Theorem 1 not evaluated: {exc}"
        ok = all(c.ok for c in checks if c.blocking)
        report = PreflightReport(ok, tuple(checks), margin, satisfied, terms, note, x0.tolist())
        self._preflight = report
        self._emit(
            "preflight",
            ("preflight passed" if ok else "preflight FAILED") + "; " + note,
            "info" if ok else "critical",
            checks=[c.__dict__ for c in checks],
            theorem_margin=margin,
            theorem_satisfied=satisfied,
            theorem_terms=terms,
        )
        if ok:
            self._set_phase(Phase.PREFLIGHT_OK)
        return report

    def _mode(self, mode: tuple[int, int], name: str, timeout_vehicle_s: float = 3.0) -> None:
        link = self._require_link()
        ok, res = link.set_mode(
            mode,
            timeout_wall_s=self._wall(timeout_vehicle_s),
            ack_timeout_wall_s=max(0.5, 1.0 / self.time_scale),
        )
        if not ok:
            st = link.telemetry()
            raise SessionError(
                f"mode {name} not confirmed (ACK {res.result_name}, vehicle reports {st.mode_name})"
            )

    def _do_hold(self) -> None:
        self._mode(MODE_HOLD, "AUTO.LOITER (Hold)")
        self._set_phase(Phase.HOLD)

    def _do_arm(self) -> None:
        link = self._require_link()
        if self._preflight is None or not self._preflight.ok:
            raise SessionError("preflight has not passed: not arming")
        st = link.telemetry()
        if st.armed:
            self._set_phase(Phase.ARMED)
            return
        self._mode(MODE_HOLD, "AUTO.LOITER (Hold)")
        t_cmd = time.monotonic()
        ok, res = link.arm(True, timeout_wall_s=self._wall(3.0))
        if not ok:
            why = link.recent_statustext(t_cmd)
            raise SessionError(
                f"arming refused (ACK {res.result_name})" + (f": {why}" if why else "")
            )
        self._set_phase(Phase.ARMED)

    # ------------------------------------------------------------------ control steps
    def _wait_state(self, after_ms: float) -> TelemetryState | None:
        """Wait for LOCAL_POSITION_NED at or after vehicle time ``after_ms``; None on a wall
        timeout of ``telemetry_timeout_s`` (scaled)."""
        link = self._require_link()
        timeout = max(self.limits.telemetry_timeout_s / self.time_scale, 0.05)
        return link.wait_position(after_ms, timeout)

    def _station_keep_u(
        self, x: np.ndarray, target: np.ndarray, max_speed_z: float | None = None
    ) -> np.ndarray:
        """Position-hold law (paper frame): world P-control to ``target`` [x, y, z, psi],
        rotated to body FLU by yaw, yaw P-control; saturated to u_max (and the climb speed)."""
        kp, kpsi = 1.0, 1.5
        v_world = kp * (target[0:3] - x[0:3])
        if max_speed_z is not None:
            v_world[2] = float(np.clip(v_world[2], -max_speed_z, max_speed_z))
        v_body = frames.world_to_body_enu(v_world, float(x[3]))
        r = kpsi * float(frames.wrap_angle(target[3] - x[3]))
        return saturate(np.array([v_body[0], v_body[1], v_body[2], r]), self.u_max)

    def _send_gated(
        self,
        u: np.ndarray,
        st: TelemetryState,
        x: np.ndarray,
        ref_eta: np.ndarray | None,
        t: float | None,
        **kw: Any,
    ):
        link = self._require_link()
        age_v, age_w = st.state_age(time.monotonic())
        dec = self.safety.gate(
            u, x=x, ref_eta=ref_eta, t=t, age_vehicle_s=age_v, age_wall_s=age_w, **kw
        )
        for ev in dec.events:
            self._emit("safety." + ev.kind, ev.message, ev.severity, action=ev.action)
        if dec.u is not None:
            link.send_body_velocity_setpoint(dec.u)
            with self._lock:
                self._last_u_sent = np.asarray(dec.u, dtype=float)
        return dec, age_v, age_w

    def _stream_simple(
        self,
        target_fn: Callable[[np.ndarray], np.ndarray],
        until: Callable[[TelemetryState, np.ndarray, float], bool],
        max_vehicle_s: float,
        what: str,
        max_speed_z: float | None = None,
        require_offboard: bool = False,
    ) -> None:
        """Station-keeping stream (one setpoint per delta of vehicle time) until ``until``
        holds or ``max_vehicle_s`` passes; each setpoint from that period's telemetry.
        ``require_offboard``: stop (SessionError) if the vehicle leaves OFFBOARD."""
        link = self._require_link()
        st0 = link.telemetry()
        start_ms = float(st0.lpn_time_ms or 0)
        next_ms = start_ms
        wall_deadline = time.monotonic() + self._wall(max_vehicle_s, 10.0)
        stale_since: float | None = None
        while True:
            self._check_interrupts()
            st = self._wait_state(next_ms)
            now = time.monotonic()
            if now > wall_deadline:
                raise SessionError(f"{what}: wall-clock guard expired")
            if st is None:
                stale_since = stale_since or now
                if (now - stale_since) * self.time_scale > max(
                    1.0, 2 * self.limits.telemetry_timeout_s
                ):
                    raise SessionError(
                        f"{what}: telemetry lost; the vehicle's failsafe is in charge"
                    )
                continue
            stale_since = None
            if require_offboard and (st.custom_mode & 0xFFFF0000) != px4_custom_mode(
                *MODE_OFFBOARD
            ):
                raise SessionError(f"{what}: vehicle left OFFBOARD (now {st.mode_name})")
            x = st.state_enu()
            elapsed = (st.lpn_time_ms - start_ms) / 1000.0
            if until(st, x, elapsed):
                return
            if elapsed > max_vehicle_s:
                raise SessionError(f"{what}: not done after {max_vehicle_s:.0f} s (vehicle time)")
            u = self._station_keep_u(x, target_fn(x), max_speed_z)
            dec, _, _ = self._send_gated(u, st, x, None, st.lpn_time_ms / 1000.0)
            if dec.action != "continue":
                raise _Interrupt("limit_" + dec.action)
            next_ms = st.lpn_time_ms + 0.75 * self.delta * 1000.0  # telemetry at >= 2/delta

    def _enter_offboard(self, target_fn: Callable[[np.ndarray], np.ndarray]) -> None:
        """Stream station-keeping setpoints for >= 1 s (vehicle time), then switch to OFFBOARD
        while streaming and confirm it from HEARTBEAT."""
        link = self._require_link()
        self._set_phase(Phase.PRESTREAM)
        self._stream_simple(target_fn, lambda s, x, e: e >= 1.0, 5.0, "pre-stream")
        target = px4_custom_mode(*MODE_OFFBOARD)
        state = {"sent_at": -1e9, "tries": 0, "hb": link.telemetry().heartbeats}

        def offboard_confirmed(st: TelemetryState, x: np.ndarray, elapsed: float) -> bool:
            if (
                st.heartbeats > state["hb"]
                and (st.custom_mode & 0xFFFF0000) == target
                and state["tries"]
            ):
                return True
            if elapsed - state["sent_at"] >= 1.0:  # (re)send the mode command every 1 s
                if state["tries"] >= 4:
                    raise SessionError(
                        f"OFFBOARD not confirmed after {state['tries']} requests "
                        f"(vehicle reports {st.mode_name})"
                    )
                state["sent_at"], state["tries"], state["hb"] = (
                    elapsed,
                    state["tries"] + 1,
                    st.heartbeats,
                )
                link.send_command_nowait(
                    mavlink.MAV_CMD_DO_SET_MODE,
                    (
                        float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                        float(MODE_OFFBOARD[0]),
                        float(MODE_OFFBOARD[1]),
                    ),
                )
            return False

        self._stream_simple(target_fn, offboard_confirmed, 6.0, "OFFBOARD switch")
        self._emit("offboard", "OFFBOARD confirmed from HEARTBEAT")

    def _do_takeoff(self) -> None:
        link = self._require_link()
        st = link.telemetry()
        if not st.armed:
            raise SessionError("not armed: arm() first")
        x = st.state_enu()
        alt = float(self.mission.vehicle.takeoff_altitude)
        # climb straight up, turning to the reference's initial heading on the way, so the
        # mission starts with no yaw error (the state Theorem 1 is checked at in preflight)
        psi0 = float(self.mission.reference.sample(0.0).eta[3])
        psi_t = float(x[3] + frames.wrap_angle(psi0 - x[3]))
        target = np.array([x[0], x[1], alt, psi_t])
        self._hover_target = target
        ground = np.array([x[0], x[1], x[2], x[3]])
        self._set_phase(Phase.TAKEOFF)
        # on the ground: hold still (zero-ish commands) for the pre-stream, then climb
        self._enter_offboard(lambda _x: ground)
        self._set_phase(Phase.TAKEOFF)
        speed = float(self.mission.vehicle.takeoff_speed)
        budget = alt / speed + 15.0

        def reached(s: TelemetryState, xx: np.ndarray, _e: float) -> bool:
            yaw_ok = abs(frames.wrap_angle(psi_t - xx[3])) < 0.05
            return abs(xx[2] - alt) < 0.1 and abs(xx[6]) < 0.2 and yaw_ok

        self._stream_simple(
            lambda _x: target,
            reached,
            budget,
            "take-off climb",
            max_speed_z=speed,
            require_offboard=True,
        )
        self._mode(MODE_HOLD, "AUTO.LOITER (Hold)")
        self._set_phase(Phase.READY)
        self._emit("takeoff", f"take-off complete at {alt:.2f} m; holding")

    def _fallback_u(self, x: np.ndarray, t_ref: float) -> np.ndarray:
        ref = self.mission.reference.sample(t_ref)
        return saturate(auxiliary_law(x, ref, self.model, self.gains), self.u_max)

    def _do_mission(self) -> str:
        link = self._require_link()
        st = link.telemetry()
        if not st.armed:
            raise SessionError("not armed/airborne: arm() and takeoff() first")
        self._build_controller()
        ref = self.mission.reference
        duration = float(self.mission.plan.track_duration_s)
        with self._lock:
            self._tracking_done = False
            self._t_ref = 0.0
        ref0 = ref.sample(0.0)
        # hold where we are while pre-streaming
        x_now = st.state_enu()
        hold_target = np.array([x_now[0], x_now[1], x_now[2], x_now[3]])
        self._enter_offboard(lambda _x: hold_target)
        st = link.telemetry()
        self._t_offset_s = (st.lpn_time_ms or 0) / 1000.0
        self._theorem_at_start(st)
        self._emit(
            "tracking",
            f"tracking started (t = 0 at vehicle time {self._t_offset_s:.3f} s); "
            f"reference starts at {np.round(ref0.eta, 2).tolist()}",
        )
        t_ref = self._track(duration)
        # tracking done: hold, then the caller lands
        self._mode(MODE_HOLD, "AUTO.LOITER (Hold)")
        self._set_phase(Phase.HOLD)
        with self._lock:
            self._tracking_done = True
        self._emit(
            "tracking_done",
            f"tracking finished at t = {t_ref:.2f} s; holding {self.mission.plan.hold_s:.1f} s",
        )
        self._wait_vehicle(self.mission.plan.hold_s)
        return "completed"

    def _theorem_at_start(self, st: TelemetryState) -> None:
        """Theorem 1 evaluated at the measured state at t = 0 (reported, never blocking)."""
        try:
            from controller.theorem import theorem1_check

            x0 = st.state_enu()
            ref = self.mission.reference
            res = theorem1_check(
                self.model,
                self.gains,
                ref.bounds(0.0, self.mission.plan.track_duration_s),
                x0,
                ref.sample(0.0),
            )
        except Exception as exc:
            self._emit("theorem1", f"Theorem 1 not evaluated at the start state: {exc}", "warning")
            return
        self.theorem_at_start = res
        verdict = (
            "holds"
            if res.satisfied
            else (
                "NOT met: the paper's recursive-feasibility guarantee does not hold for this flight"
            )
        )
        self._emit(
            "theorem1",
            f"Theorem 1 at the measured start state: margin {res.margin:+.3f}, {verdict}",
            "info" if res.satisfied else "warning",
            margin=float(res.margin),
            satisfied=bool(res.satisfied),
            terms=dict(res.terms),
        )

    def _wait_vehicle(self, seconds: float) -> None:
        """Wait ``seconds`` of vehicle time (interruptible)."""
        link = self._require_link()
        st = link.telemetry()
        start = st.vehicle_time_ms or 0
        deadline = time.monotonic() + self._wall(seconds, 5.0)
        while time.monotonic() < deadline:
            self._check_interrupts()
            s = link.wait_for(lambda s: (s.vehicle_time_ms or 0) >= start + seconds * 1000.0, 0.1)
            if s is not None:
                return

    def _track(self, duration: float) -> float:
        """The NMPC loop; returns the reference time reached."""
        link = self._require_link()
        ref = self.mission.reference
        delta_ms = self.delta * 1000.0
        tol_ms = delta_ms / 4.0  # telemetry comes at >= 2/delta: accept a sample this early
        st = link.telemetry()
        tick_ms = float(st.lpn_time_ms or 0)  # the grid: t0 + k delta (vehicle time)
        next_ms = tick_ms - tol_ms
        stale_since: float | None = None
        self._set_phase(Phase.TRACKING)
        offboard_mode = px4_custom_mode(*MODE_OFFBOARD)
        t_ref = 0.0
        while True:
            try:
                self._check_interrupts(("abort", "land", "pause"))
            except _Interrupt as it:
                if it.kind != "pause":
                    raise
                self._pause_tracking()
                st = link.telemetry()
                tick_ms = float(st.lpn_time_ms or 0)
                next_ms = tick_ms - tol_ms
                continue
            st_new = self._wait_state(next_ms)
            now = time.monotonic()
            if st_new is None:
                with self._lock:
                    self._missed_periods += 1
                stale_since = stale_since or now
                lost_for = (now - stale_since) * self.time_scale
                if lost_for > max(1.0, 2 * self.limits.telemetry_timeout_s):
                    self._emit(
                        "telemetry_lost",
                        "telemetry lost: no setpoints sent; the vehicle's "
                        "offboard-loss failsafe is in charge",
                        "critical",
                    )
                    raise _Interrupt("telemetry_lost")
                continue
            stale_since = None
            st = st_new
            if (st.custom_mode & 0xFFFF0000) != offboard_mode:
                self._reason = (
                    f"vehicle left OFFBOARD (now {st.mode_name}): its failsafe or a "
                    "pilot took over; mission stopped"
                )
                self._emit("left_offboard", self._reason, "critical")
                self.safety.record_external(
                    "left_offboard", "critical", self._reason, (st.lpn_time_ms or 0) / 1000.0
                )
                raise _Interrupt("left_offboard")
            t_state_ms = float(st.lpn_time_ms)
            # next grid tick after this state; ticks skipped on the way are missed periods
            k = max(1, math.floor((t_state_ms + tol_ms - tick_ms) / delta_ms) + 1)
            if k > 1 and self._steps > 0:
                with self._lock:
                    self._missed_periods += k - 1
            tick_ms += k * delta_ms
            next_ms = tick_ms - tol_ms
            t_ref = t_state_ms / 1000.0 - self._t_offset_s
            if t_ref >= duration:
                break
            x = st.state_enu()
            r = ref.sample(t_ref)
            t_solve0 = time.monotonic()
            try:
                rec = self.controller.step(x, t_ref, ref)
                u_nmpc = np.asarray(rec.u, dtype=float)
                h = np.asarray(rec.h, dtype=float)
                h_sat = saturate(h, self.u_max)  # rec.h_saturated is a flag
                fb, fb_reason = bool(rec.fallback), str(rec.fallback_reason or "")
                solve_ms, status = float(rec.solve_ms), str(rec.status)
                iters, V, margin = int(rec.iterations), float(rec.V), float(rec.margin)
            except Exception as exc:  # controller crash: certified fallback, flagged
                rec = None
                h = auxiliary_law(x, r, self.model, self.gains)
                h_sat = saturate(h, self.u_max)
                u_nmpc, fb, fb_reason = h_sat, True, f"controller error: {exc}"
                solve_ms, status, iters = (time.monotonic() - t_solve0) * 1000.0, "error", 0
                V, margin = lyapunov_value(x, r, self.gains), 0.0
            # deadline: this loop's own latency (state received -> setpoint ready), in vehicle
            # time, must stay within one period; transport latency is not the loop's fault
            late_ms = (
                (time.monotonic() - (st.lpn_wall or time.monotonic())) * 1000.0 * self.time_scale
            )
            deadline_missed = late_ms > delta_ms
            u_out = u_nmpc
            st_send, x_send = st, x
            if deadline_missed:
                st_send = link.telemetry()
                x_send = st_send.state_enu()
                t_send_ref = (st_send.lpn_time_ms or t_state_ms) / 1000.0 - self._t_offset_s
                u_out = self._fallback_u(x_send, t_send_ref)
            dec, age_v, age_w = self._send_gated(
                u_out,
                st_send,
                x_send,
                r.eta,
                t_state_ms / 1000.0,
                h_saturated=h_sat,
                controller_fallback=fb,
                fallback_reason=fb_reason,
                deadline_missed=deadline_missed,
            )
            with self._lock:
                self._steps += 1
                self._t_ref = t_ref
                self._last_step = rec
                if math.isfinite(solve_ms):
                    self._solve_ms.append(solve_ms)
            self.record.log_step(
                StepRow(
                    step=self._steps,
                    t_vehicle_s=t_state_ms / 1000.0,
                    t_ref_s=t_ref,
                    phase="track",
                    x=x,
                    ref_eta=r.eta,
                    ref_eta_dot=r.eta_dot,
                    u_sent=dec.u,
                    u_nmpc=u_nmpc,
                    h=h,
                    V=V,
                    margin=margin,
                    solve_ms=solve_ms,
                    iterations=iters,
                    status=status,
                    fallback=fb or deadline_missed,
                    fallback_reason=("missed deadline" if deadline_missed else fb_reason),
                    deadline_missed=deadline_missed,
                    safety_action=dec.action,
                    age_vehicle_s=age_v,
                    age_wall_s=age_w,
                )
            )
            if dec.action != "continue":
                raise _Interrupt("limit_" + dec.action)
        return t_ref

    def _pause_tracking(self) -> None:
        link = self._require_link()
        self._mode(MODE_HOLD, "AUTO.LOITER (Hold)")
        self._set_phase(Phase.PAUSED)
        paused_at = (link.telemetry().lpn_time_ms or 0) / 1000.0
        self._emit("paused", f"paused at t = {self._t_ref:.2f} s (Hold)")
        deadline = time.monotonic() + 24 * 3600.0
        while time.monotonic() < deadline:
            self._check_interrupts(("abort", "land"))
            with self._lock:
                if "resume" in self._interrupts:
                    self._interrupts.remove("resume")
                    break
            time.sleep(0.02)
        st = link.telemetry()
        x = st.state_enu()
        hold = np.array([x[0], x[1], x[2], x[3]])
        self._enter_offboard(lambda _x: hold)
        resumed_at = (link.telemetry().lpn_time_ms or 0) / 1000.0
        self._t_offset_s += resumed_at - paused_at
        self._set_phase(Phase.TRACKING)
        self._emit("resumed", f"resumed at t = {self._t_ref:.2f} s")

    def _do_land(self) -> None:
        link = self._require_link()
        self._set_phase(Phase.LANDING)
        self._mode(MODE_LAND, "AUTO.LAND")
        st0 = link.telemetry()
        alt = st0.state_enu()[2] if st0.has_state() else 5.0
        budget = max(alt, 0.0) / max(self.mission.vehicle.land_speed, 0.1) + 20.0
        st = link.wait_for(
            lambda s: s.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, self._wall(budget, 10.0)
        )
        if st is None:
            raise SessionError(f"not landed after {budget:.0f} s (vehicle time)")
        st = link.wait_for(lambda s: not s.armed, self._wall(5.0, 3.0))
        if st is None:  # PX4 disarms itself after COM_DISARM_LAND; ask if it did not
            ok, res = link.arm(False, timeout_wall_s=self._wall(3.0))
            if not ok:
                raise SessionError(f"landed but still armed (disarm ACK {res.result_name})")
        self._set_phase(Phase.LANDED)
        self._emit("landed", "landed and disarmed")

    def _do_abort(self) -> None:
        try:
            self._mode(MODE_HOLD, "AUTO.LOITER (Hold)", timeout_vehicle_s=2.0)
        except SessionError as exc:
            self._emit("abort", f"Hold not confirmed ({exc}); landing anyway", "warning")
        self._do_land()
        with self._lock:
            self._result = "aborted"


    def write_summary(
        self, result: str, reason: str, preflight: PreflightReport | None = None, **extra: Any
    ) -> tuple[dict[str, Any], bool, str]:
        """Write ``summary.json`` — the one place a run's summary is made, headless or TUI.

        A mission flown to the end that broke a limit (setpoint above u_max, tracking error
        above the mission's limit, an obstacle's physical radius entered) keeps ``result``
        "completed" with ``within_limits`` False and the breaches in ``reason``.
        Returns (summary, within_limits, reason)."""
        mission = self.mission
        st = self.link.telemetry() if self.link is not None else TelemetryState()
        m = self.record.metrics()
        within = _within_limits(mission, m)
        if result == "completed" and not within:
            reason = "mission flown, but outside its limits: " + _limit_breaches(mission, m)
        with self._lock:
            self._result, self._reason = result, reason
        summary = self.record.write_summary(
            result,
            reason,
            ended_landed_disarmed=_landed_disarmed(st),
            safety_events=dict(self.safety.counts),
            missed_periods=self._missed_periods,
            missed_deadlines=self.safety.missed_deadlines,
            theorem1_margin=None if preflight is None else preflight.theorem_margin,
            theorem1_satisfied=None if preflight is None else preflight.theorem_satisfied,
            theorem1_terms={} if preflight is None else preflight.theorem_terms,
            theorem1_margin_at_start=(
                None if self.theorem_at_start is None else float(self.theorem_at_start.margin)
            ),
            time_scale=self.time_scale,
            setpoints_sent=0 if self.link is None else self.link.sent_setpoints,
            max_tracking_error_limit=float(mission.safety.max_tracking_error),
            within_limits=bool(within and result == "completed"),
            **extra,
        )
        return summary, within, reason

def _landed_disarmed(st: TelemetryState) -> bool:
    return st.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND and not st.armed


def run_mission(
    mission: Any,
    connect_url: str,
    out_dir: str | Path | None = None,
    *,
    signing_key: bytes | None = None,
    time_scale: float = 1.0,
    on_event: Callable[[SessionEvent], None] | None = None,
    on_session: Callable[[FlightSession], None] | None = None,
    connect_timeout_s: float = 15.0,
    controller_factory: Callable[[Any], Any] | None = None,
) -> RunResult:
    """Fly ``mission`` end to end, headless: connect, preflight, arm, take off, track, hold,
    land, wait landed+disarmed; writes the run directory and returns the result.

    ``on_session`` receives the session right after it is created (progress displays poll its
    :meth:`FlightSession.snapshot`)."""
    session = FlightSession(
        mission,
        connect_url,
        out_dir,
        signing_key=signing_key,
        time_scale=time_scale,
        on_event=on_event,
        connect_timeout_s=connect_timeout_s,
        controller_factory=controller_factory,
    )
    if on_session is not None:
        on_session(session)
    result, reason = "failed", ""
    preflight: PreflightReport | None = None
    airborne = False
    try:
        session.connect()
        preflight = session.preflight()
        if not preflight.ok:
            failed = [c for c in preflight.checks if c.blocking and not c.ok]
            reason = "preflight failed: " + "; ".join(f"{c.name}: {c.detail}" for c in failed)
            raise SessionError(reason)
        session.arm()
        airborne = True
        session.takeoff()
        outcome = session.start_mission()
        if outcome == "completed":
            if mission.plan.land:
                session.land()
            result, reason = "completed", "mission flown"
        else:
            trip = session.safety.tripped
            result = "aborted"
            reason = session._reason or (
                trip.message if trip is not None else f"mission ended: {outcome}"
            )
            st = session.link.telemetry() if session.link is not None else TelemetryState()
            if st.armed and st.connected and not st.link_lost:
                # headless: nobody to decide after a Hold, so land after plan.hold_s
                session._emit("headless_land", "headless run: landing after the abort hold")
                session._call(
                    lambda: (session._wait_vehicle(mission.plan.hold_s), session._do_land()),
                    session._wall(120.0, 30.0),
                )
    except _Interrupt as it:  # pragma: no cover - handled inside jobs
        result, reason = "aborted", it.kind
    except (SessionError, LinkError) as exc:
        reason = reason or str(exc)
        result = "failed"
        session._emit("failed", f"run failed: {exc}", "critical")
        st = session.link.telemetry() if session.link is not None else TelemetryState()
        if airborne:
            result = "aborted"
            if st.armed and st.connected and not st.link_lost:
                try:
                    session._call(session._do_abort, session._wall(120.0, 30.0))
                except Exception as exc2:
                    reason += f"; abort landing failed: {exc2}"
    except Exception as exc:  # unexpected: record it, try to land
        result, reason = "failed", f"internal error: {exc!r}"
        session._emit("failed", reason + "\n" + traceback.format_exc(), "critical")
        st = session.link.telemetry() if session.link is not None else TelemetryState()
        if airborne and st.armed:
            with contextlib.suppress(Exception):
                session._call(session._do_abort, session._wall(120.0, 30.0))
    summary, within, reason = session.write_summary(result, reason, preflight)
    ok = result == "completed" and within
    session._emit("result", f"{result}: {reason}", "info" if ok else "critical")
    session.close()
    return RunResult(result, reason, session.run_dir, summary, preflight, within)


def _within_limits(mission: Any, m: dict[str, Any]) -> bool:
    return not _limit_breaches(mission, m)


def _limit_breaches(mission: Any, m: dict[str, Any]) -> str:
    out = []
    if m["u_max_violations"]:
        out.append(f"{m['u_max_violations']} setpoints above u_max")
    if m["max_err_m"] is not None and m["max_err_m"] > mission.safety.max_tracking_error:
        out.append(
            f"max tracking error {m['max_err_m']:.2f} m > {mission.safety.max_tracking_error} m"
        )
    for name, c in zip([o.name for o in mission.obstacles], m["min_clearance_m"], strict=False):
        if c is not None and c < 0:
            out.append(f"obstacle {name} penetrated ({c:.2f} m)")
    return "; ".join(out)
