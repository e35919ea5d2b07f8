"""The flight session: one flight of one mission over one MAVLink connection, as an actor.

Threads, not asyncio: the link has a receive thread and a heartbeat thread; the session has
one control thread that runs every operator command as a job, in order, and inside
``start_mission`` the NMPC loop (:mod:`gcs.engine.tracking`). A UI calls the methods from its
own threads and reads :meth:`FlightSession.snapshot` and :attr:`FlightSession.events`.

Interrupts: :meth:`pause`, :meth:`resume`, :meth:`land`, :meth:`abort` and :meth:`close` stop
what the control thread runs within one control period; how each is carried out is
:mod:`gcs.engine.interrupts`. Land and abort are urgent jobs: they run next, ahead of (and
cancelling) queued commands. Every job's outcome is observable: a job that fails emits a
``command_failed`` event (events.jsonl) and a log line, one an interrupt cut short a
``command_interrupted`` event (info when an operator command posted the interrupt, else a
warning), whether or not a caller waits for its Future (:mod:`gcs.engine.actor`).

Waits: commands that fly (take-off, mission, land) are bounded by progress, not a constant:
the caller gives up only when the control thread shows no sign of life for
``stall_timeout_s`` wall seconds, so a pause may last as long as the operator wants.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import queue
import sys
import time
from collections.abc import Callable
from concurrent.futures import Future
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from controller.simulate import Controller
from controller.theorem import Theorem1Result
from gcs.engine.actor import ControlThread
from gcs.engine.interrupts import InterruptHandler, stale_interrupts
from gcs.engine.measure import PhaseTimeline, measure_flight
from gcs.engine.params import ChangedParams
from gcs.engine.paths import PathFlier
from gcs.engine.preflight import plan_check, preflight_report
from gcs.engine.procedures import Procedures
from gcs.engine.snapshot import build_snapshot
from gcs.engine.state import FlightState, landed_disarmed
from gcs.engine.summary import link_fields, plan_fields, write_run_summary
from gcs.engine.tracking import Tracker
from gcs.engine.types import (
    Interrupt,
    InterruptBox,
    JobInterrupted,
    Outcome,
    Phase,
    PreflightCheck,
    PreflightReport,
    Result,
    SessionEvent,
    SessionSnapshot,
)
from gcs.engine.watchdog import StreamWatchdog
from gcs.events import LINK_KINDS, EventKind, SafetyKind, Severity
from gcs.link import TelemetryState, VehicleLink
from gcs.link.lockstep import LockstepGroup
from gcs.mission import Mission
from gcs.plan import PlanReport, plan_report
from gcs.plan.flight import TRANSIT_TOL_M
from gcs.record import FlightRecord, default_run_dir
from gcs.safety import Limits, SafetyMonitor
from mavcommon.tlog import TlogWriter

log = logging.getLogger("gcs.engine")

LinkFactory = Callable[..., VehicleLink]


def _utc() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


class FlightSession:
    """One flight of one mission over one MAVLink connection (see the module docstring).

    Waiting commands: :meth:`connect`, :meth:`preflight`, :meth:`arm`, :meth:`takeoff`,
    :meth:`start_mission`, :meth:`land`. Never waiting: :meth:`pause`, :meth:`resume`,
    :meth:`abort`. ``time_scale`` is the vehicle's speed factor (``--speed K``); waits are in
    vehicle time (:mod:`gcs.engine.clock`). ``link_factory`` builds the link (default
    :class:`gcs.link.VehicleLink`; tests pass a fake with the same public API).
    ``restore_params``: parameters the autopilot's preflight changed (ArduPilot's
    GUID_TIMEOUT) are set back to their old values at :meth:`close` (False: left as set)."""

    def __init__(
        self,
        mission: Mission,
        connect_url: str,
        out_dir: str | Path | None = None,
        *,
        signing_key: bytes | None = None,
        time_scale: float = 1.0,
        on_event: Callable[[SessionEvent], None] | None = None,
        controller_factory: Callable[[Mission], Controller] | None = None,
        connect_timeout_s: float = 15.0,
        link_factory: LinkFactory | None = None,
        stall_timeout_s: float = 120.0,
        restore_params: bool = True,
        strict: bool = False,
        plan: PlanReport | None = None,
        lockstep: bool = False,
        lockstep_group: LockstepGroup | None = None,
    ) -> None:
        if lockstep_group is not None:
            lockstep = True
        self._init_settings(mission, connect_url, out_dir, time_scale, connect_timeout_s,
                            stall_timeout_s, lockstep, lockstep_group)
        self.link: VehicleLink | None = None
        self.controller: Controller | None = None
        self.theorem_at_start: Theorem1Result | None = None  # at the measured t = 0 state
        self._signing_key = signing_key
        self._on_event = on_event
        self._controller_factory = controller_factory
        self._link_factory: LinkFactory = link_factory or VehicleLink
        self._init_engine(restore_params)
        #: the Future of the last :meth:`abort` (None: no abort asked)
        self.abort_job: Future | None = None
        #: the whole-flight plan (``gcs.plan.plan_report``), computed in preflight if not given
        self.plan: PlanReport | None = plan
        self.strict = bool(strict)
        self._init_phases()
        self._init_control_thread()

    def _init_settings(self, mission: Mission, connect_url: str, out_dir: str | Path | None,
                       time_scale: float, connect_timeout_s: float, stall_timeout_s: float,
                       lockstep: bool, lockstep_group: LockstepGroup | None) -> None:
        """The mission and what follows from it: clocks, run directory and record, the
        controller's period, u_max, the limits and the safety monitor."""
        self.mission = mission
        #: the fleet whose worlds advance with this one (lockstep; its jobs are participants)
        self.lockstep_group = lockstep_group
        self.connect_url = connect_url
        #: fly on lockstep grants (a sitl-mock --lockstep vehicle; docs/lockstep.md): every
        #: wait then advances the vehicle's world, and vehicle time is the only clock
        self.lockstep = bool(lockstep)
        self.time_scale = 1.0 if lockstep else max(float(time_scale), 1e-3)
        self.run_dir = Path(out_dir) if out_dir is not None else default_run_dir(mission.name)
        self.record = FlightRecord(self.run_dir, mission)
        self.connect_timeout_s = connect_timeout_s
        self.stall_timeout_s = float(stall_timeout_s)
        self.events: queue.Queue[SessionEvent] = queue.Queue()
        self.model = mission.vehicle.model
        self.config = mission.controller
        if self.lockstep and self.config.deadline_s is not None:
            # in lockstep the vehicle's world waits for each step: a wall-clock solve budget
            # would only make the flight depend on the machine's load (docs/lockstep.md)
            self.config = dataclasses.replace(self.config, deadline_s=None)
        self.delta = float(self.config.delta)
        self.u_max = np.asarray(self.model.u_max, dtype=float)
        self.limits = Limits.from_mission(mission.safety, self.u_max, mission.obstacles)
        self.safety = SafetyMonitor(self.limits, self.time_scale)

    def _init_engine(self, restore_params: bool) -> None:
        """The shared flight state, the interrupt box, the procedures, the changed-parameter
        book and the stream watchdog (started)."""
        self._state = FlightState()
        self._interrupts = InterruptBox()
        self._proc = Procedures(
            self.mission,
            self.limits,
            self.safety,
            self.record,
            self._state,
            self._interrupts,
            self._emit,
            lambda: self.link,
            self.time_scale,
        )
        self._preflight: PreflightReport | None = None
        self._params = ChangedParams(self._emit, self.time_scale, restore=restore_params)
        #: parameters the autopilot's preflight changed: name -> value before the first change
        self.changed_params: dict[str, float] = self._params.changed
        #: name -> True once set back to its old value (confirmed), False if that failed
        self.restored_params: dict[str, bool] = self._params.restored
        self._watchdog = StreamWatchdog(self._state, self._proc, self.time_scale, self.lockstep)
        self._watchdog.start()

    def _init_phases(self) -> None:
        """The phase timeline, the path flier (routes, clear landing) and the interrupt
        handler."""
        #: when each flight phase began (whole-flight measurement, :mod:`gcs.engine.measure`)
        self.timeline = PhaseTimeline()
        self.paths = PathFlier(
            self._proc,
            self._build_controller,
            lambda: self.timeline.current,
            lambda phase: self.timeline.pin(phase, self._vehicle_time_s()),
        )
        self._handler = InterruptHandler(
            self._proc,
            self._state,
            self.safety,
            self.limits,
            self.paths,
            self.timeline,
            self._emit,
            self._vehicle_time_s,
        )

    def _init_control_thread(self) -> None:
        """The control thread that runs every job (the lockstep group's member when in one)."""
        lockstep_group = self.lockstep_group
        # The control thread shares the GIL with the receive thread: hand it over quickly.
        if sys.getswitchinterval() > 0.001:
            sys.setswitchinterval(0.001)
        self._control = ControlThread(
            on_start=self._job_starts,
            on_end=None if lockstep_group is None else lockstep_group.leave,
            on_failure=self._job_failed,
            on_cancel=lambda name, why: self._emit("command_cancelled", f"{name} {why}", "warning"),
            last_beat_wall=lambda: self._state.beat_wall,
            stall_timeout_s=self.stall_timeout_s,
        )
        self._busy = self._control.busy

    # ================================================================== actor plumbing
    def _job_starts(self, urgent: bool) -> None:
        """On the control thread, before a job: a sign of life; interrupts aimed at an
        earlier job do not carry over (an urgent job serves ABORT/LAND)."""
        if self.lockstep_group is not None:
            self.lockstep_group.enter()
        self._state.beat()
        self._interrupts.discard(*stale_interrupts(urgent))

    def _job_failed(self, name: str, exc: BaseException) -> None:
        if isinstance(exc, JobInterrupted):  # cut short, and the interrupt was carried out
            severity = "info" if exc.by_operator else "warning"
            self._emit("command_interrupted", str(exc), severity, command=name,
                       interrupt=exc.kind.value)
            log.info("%s", exc)
            return
        self._emit("command_failed", f"{name} failed: {exc}", "critical", command=name)
        log.warning("%s failed: %s", name, exc)

    def submit(self, fn: Callable[[], Any], *, urgent: bool = False) -> Future:
        """Run ``fn`` on the control thread; returns its Future. ``urgent``: ahead of every
        queued job (which are cancelled). A failure is also emitted as ``command_failed``."""
        return self._control.submit(fn, urgent=urgent)

    def _emit(self, kind: EventKind | str, message: str, severity: Severity | str = Severity.INFO,
              **data: Any) -> None:
        t = self._vehicle_time_s()
        ev = SessionEvent(kind, message, severity, t, _utc(), data)  # refuses an unknown kind
        if ev.kind == EventKind.PHASE:
            self.timeline.engine_phase(str(data.get("phase", "")), t)
        elif ev.kind == EventKind.FLIGHT_PHASE:
            self.timeline.enter(str(data.get("phase", "")), t)
        self.record.log_event(ev.kind, message, t, severity=ev.severity, **data)
        self.events.put(ev)
        if self._on_event is not None:
            with contextlib.suppress(Exception):  # a UI callback must not kill the loop
                self._on_event(ev)

    def _on_link_event(self, kind: str, message: str, data: dict[str, Any]) -> None:
        """A link event as a session event (one of :data:`gcs.events.LINK_KINDS`; another is
        kept as ``link_other`` with its kind in the data, never dropped)."""
        if kind not in LINK_KINDS:
            log.warning("link event of unknown kind %r: %s", kind, message)
            data, kind = {**data, "link_kind": kind}, EventKind.LINK_OTHER
        severity = Severity.INFO
        if kind == EventKind.LINK_LOST:
            severity = Severity.CRITICAL
            self.safety.record_external(
                SafetyKind.LINK_LOST, Severity.CRITICAL, message, self._vehicle_time_s()
            )
        elif kind == EventKind.STATUSTEXT:
            sev = int(data.get("severity", 6))
            severity = (Severity.CRITICAL if sev <= 2
                        else (Severity.WARNING if sev <= 4 else Severity.INFO))
        self._emit(kind, message, severity, **data)

    def _vehicle_time_s(self) -> float | None:
        if self.link is None:
            return None
        st = self.link.telemetry()
        return None if st.vehicle_time_ms is None else st.vehicle_time_ms / 1000.0

    # ================================================================== commands
    @property
    def closed(self) -> bool:
        """True once :meth:`close` was called."""
        return self._control.closed

    def connect(self, timeout_s: float | None = None) -> TelemetryState:
        """Open the link, wait for the vehicle's HEARTBEAT, request the telemetry streams."""
        t = timeout_s or self.connect_timeout_s

        def connect() -> TelemetryState:
            return self._do_connect(t)

        return self._control.call(connect, t + 30.0)

    def preflight(self) -> PreflightReport:
        """Checks (mission, link, landed, disarmed, healthy), builds the NMPC, Theorem 1."""
        return self._control.call(self._do_preflight, 600.0)

    def arm(self) -> None:
        """Hold mode, then arm (confirmed from HEARTBEAT). Needs a passed preflight."""

        def arm() -> None:
            self._proc.arm(self._preflight)

        self._control.call(self._handler.guarded(arm), 30.0)

    def takeoff(self) -> None:
        """Offboard climb to the mission's take-off altitude (or, where the plan found the
        column above home blocked, to the height where it leaves it), then Hold."""

        def takeoff() -> None:
            self._proc.takeoff(altitude=self._takeoff_altitude())

        self._control.wait(self.submit(self._handler.guarded(takeoff)), "takeoff")

    def _takeoff_altitude(self) -> float | None:
        ph = None if self.plan is None else self.plan.phase("takeoff")
        if ph is None or not ph.rerouted or ph.planned is None:
            return None
        return float(ph.planned.p[-1][2])

    def start_mission(self) -> Outcome:
        """Pre-stream, OFFBOARD, track the reference for the planned time, then Hold for
        ``hold_s``. Returns :attr:`Outcome.COMPLETED` when tracking ended normally, else how
        it was interrupted. Waits as long as the flight makes progress (pauses included)."""
        return self._control.wait(
            self.submit(self._handler.guarded(self._do_mission, raise_after=False)), "start_mission"
        )

    def run_procedure(self, fn: Callable[[Procedures], Outcome], name: str) -> Outcome:
        """Run a flight procedure of the caller's (e.g. :mod:`gcs.engine.excitation`) on the
        control thread with this session's procedures, interrupts handled as for a mission;
        returns its :class:`Outcome`. Waits as long as it makes progress."""

        def job() -> Outcome:
            return fn(self._proc)

        job.__name__ = name
        return self._control.wait(self.submit(self._handler.guarded(job, raise_after=False)), name)

    def land(self, *, after_s: float = 0.0) -> None:
        """AUTO.LAND now (after ``after_s`` s of vehicle time in Hold) and wait until landed
        and disarmed; a vehicle already in its land mode (its own failsafe's landing) is left
        to land, only waited for. Interrupts what runs and goes ahead of queued commands."""
        if self._busy.is_set():
            self._interrupts.post(Interrupt.LAND)

        def land() -> None:
            if self._proc.vehicle_landing():  # its failsafe lands it: no Hold, no route
                self._proc.land()
                return
            if after_s > 0 and not landed_disarmed(self._proc.link().telemetry()):
                self._proc.hold()
                self._proc.wait_vehicle(after_s)
            self.paths.land_clear()

        self._control.wait(self.submit(self._handler.guarded(land), urgent=True), "land")

    def pause(self) -> Future | None:
        """Hold now (AUTO.LOITER). During a mission the mission clock stops until
        :meth:`resume`; otherwise the vehicle is just put in Hold (returns that job's Future;
        its outcome is also an event). Never waits."""
        if self._busy.is_set():
            self._interrupts.post(Interrupt.PAUSE)
            return None
        return self.submit(self._handler.guarded(self._proc.hold))

    def resume(self) -> None:
        """Continue a paused mission (setpoints ~1 s, OFFBOARD, tracking from where it paused)."""
        if self._busy.is_set():
            self._interrupts.post(Interrupt.RESUME)
        else:
            self._emit("resume", "nothing to resume: no mission is paused", "warning")

    def abort(self, *, reason: str | None = None) -> Future:
        """Immediate Hold, then land: interrupts what runs, goes ahead of queued commands.
        Never waits; returns the abort job's Future (its outcome is also an event).
        ``reason`` None: an operator abort (counted as a safety event); else the engine's."""
        if reason is None:
            self._emit("operator_abort", "operator abort: hold, then land", "critical")
            self.safety.record_external(
                "operator_abort", "critical", "operator abort", self._vehicle_time_s(), "hold"
            )
        else:
            self._emit("abort", f"abort ({reason}): hold, then land", "critical")
        if self._busy.is_set():
            self._interrupts.post(Interrupt.ABORT)
        fut = self.submit(self._handler.guarded(self._handler.abort), urgent=True)
        self.abort_job = fut
        return fut

    def note(self, kind: EventKind | str, message: str,
             severity: Severity | str = Severity.INFO) -> None:
        """Add an event of the caller's to the session's events and events.jsonl (``kind``
        one of :class:`gcs.events.EventKind`)."""
        self._emit(kind, message, severity)

    def close(self) -> None:
        """Stop the control thread and the link; closes the record (summary kept as written)."""
        if self._control.closed:
            return
        self._control.closed = True  # no job is taken from here on
        self._interrupts.post(Interrupt.CLOSE)  # a running job stops; so does its stream
        self._control.stop("cancelled: session closed")
        self._watchdog.stop()
        if self.link is not None:
            self.restore_params()
            self.link.close()
        self.record.close()
        with self._state.lock:
            self._state.phase = Phase.CLOSED

    def restore_params(self) -> None:
        """Set the parameters the autopilot's preflight changed back to their old values
        (PARAM_SET confirmed by PARAM_VALUE), once; with ``restore_params=False`` leave them
        as set (an event says so). Call it once the vehicle is down; :meth:`close` does."""
        self._params.set_back(self.link)

    # ================================================================== snapshot
    def snapshot(self) -> SessionSnapshot:
        """A consistent view for a UI (cheap; call it at any rate from any thread)."""
        return build_snapshot(self.link, self._state, self.mission, self.safety, self.run_dir)

    # ================================================================== jobs
    def _do_connect(self, timeout_s: float) -> TelemetryState:
        if self.link is None:
            extra: dict[str, Any] = {"lockstep": True} if self.lockstep else {}
            if self.lockstep_group is not None:
                extra["lockstep_group"] = self.lockstep_group
            self.link = self._link_factory(
                self.connect_url,
                signing_key=self._signing_key,
                tlog_path=self.record.tlog_path,
                time_scale=self.time_scale,
                on_event=self._on_link_event,
                **extra,
            )
            tlog = getattr(self.link, "tlog", None)
            if isinstance(tlog, TlogWriter):  # its write failures count as the record's
                tlog.watch(self.record.watch)
            self.link.start()
        return self._proc.connect(self.link, timeout_s)

    def _build_controller(self) -> Controller:
        if self.controller is None:
            if self._controller_factory is not None:
                self.controller = self._controller_factory(self.mission)
            else:
                # lazy: CasADi (controller.nmpc): the TUI's own process loads the engine but builds
                # no controller (its flight child does)
                from controller.nmpc import NmpcController

                self.controller = NmpcController(
                    self.model, self.config, list(self.mission.obstacles)
                )
        return self.controller

    def _do_preflight(self) -> PreflightReport:
        backend_check: PreflightCheck | None = None
        try:
            t0 = time.monotonic()
            built = self._build_controller()
            ready = f"NMPC ready ({time.monotonic() - t0:.1f} s)"
            info = getattr(built, "backend_info", None)  # a test's controller may have none
            if info is not None:
                ready += f": {info.describe()}"
                if info.warning:  # flown, slower: a warning, never a refusal
                    backend_check = PreflightCheck("NMPC back-end", False, info.warning, False)
                    self._emit("controller", info.warning, "warning")
            ctrl = PreflightCheck("controller", True, ready)
        except Exception as exc:
            ctrl = PreflightCheck("controller", False, f"NMPC build failed: {exc}")
        ap_checks: list[PreflightCheck] = []
        if self.link is not None and self.link.telemetry().connected:
            prepared = self._proc.prepare()
            self._params.note(prepared.changed_params)
            ap_checks = [
                PreflightCheck(c.name, c.ok, c.detail, c.blocking) for c in prepared.checks
            ]
        ap_checks.append(self._record_check())
        st = self.link.telemetry() if self.link is not None else TelemetryState()
        report = preflight_report(
            st,
            self.mission,
            ctrl,
            now_wall=self.link.now_wall() if self.link is not None else time.monotonic(),
            autopilot_checks=tuple(ap_checks),
            plan_check=self._plan_check(),
            backend_check=backend_check,
        )
        self._preflight = report
        self._emit(
            "preflight",
            ("preflight passed" if report.ok else "preflight FAILED") + "; " + report.theorem_note,
            "info" if report.ok else "critical",
            checks=[c.__dict__ for c in report.checks],
            theorem_margin=report.theorem_margin,
            theorem_satisfied=report.theorem_satisfied,
            theorem_terms=report.theorem_terms,
        )
        if report.ok:
            self._proc.set_phase(Phase.PREFLIGHT_OK)
        return report

    def _record_check(self) -> PreflightCheck:
        """The flight record is being written (blocking: a disk already full or gone
        read-only is found before arming, not during the flight)."""
        first = self.record.watch.first
        if first is None:
            return PreflightCheck("record", True, f"flight record: {self.run_dir}")
        return PreflightCheck("record", False, f"flight record: {first.file} cannot be "
                              f"written ({first.error})")

    def _plan_check(self) -> PreflightCheck:
        """The whole-flight plan (made once, here if ``gcs run`` did not pass it) as a preflight
        check, blocking when refused."""
        try:
            if self.plan is None:
                self.plan = plan_report(self.mission)
        except Exception as exc:
            return PreflightCheck("plan", False, f"the whole-flight plan failed: {exc}")
        return plan_check(self.plan, self.strict)

    def _do_mission(self) -> Outcome:
        tracker = Tracker(self._proc, self._build_controller())
        transit = None if self.plan is None else self.plan.phase("transit")
        if transit is not None and transit.rerouted and transit.planned is not None:
            goal = np.asarray(self.mission.reference.sample(0.0).eta[0:3], dtype=float)
            x = self._proc.link().telemetry().state_enu()
            if float(np.linalg.norm(goal - x[0:3])) > TRANSIT_TOL_M:
                self.paths.fly_route(
                    transit.planned.p, "transit", "planned transit to the reference's start"
                )
        try:
            return tracker.fly()
        finally:
            if tracker.theorem_at_start is not None:
                self.theorem_at_start = tracker.theorem_at_start

    # ================================================================== summary
    def write_summary(
        self,
        result: Result | str,
        reason: str,
        preflight: PreflightReport | None = None,
        **extra: Any,
    ) -> tuple[dict[str, Any], bool, str]:
        """Write ``summary.json`` — the one place a run's summary is made, headless or TUI.

        A mission flown to the end that broke a limit (setpoint above u_max, tracking error
        above the mission's limit, an obstacle's physical radius entered) keeps ``result``
        "completed" with ``within_limits`` False and the breaches in ``reason``.
        Returns (summary, within_limits, reason); ``result`` a :class:`Result` or its string
        (another is a ValueError)."""
        result = Result(result)
        st = self.link.telemetry() if self.link is not None else TelemetryState()
        with self._state.lock:
            missed = self._state.missed_periods
        try:
            figures = measure_flight(self.record.tlog_path, self.mission, self.timeline)
        except Exception as exc:  # a broken tlog must not cost the summary
            figures = measure_flight(self.run_dir / "missing.tlog", self.mission, PhaseTimeline())
            figures.note = f"whole-flight measurement failed: {exc}"
        if figures.series:
            self.record.write_flight_csv(figures.series)
        extra.setdefault("phase_timeline", self.timeline.as_list())
        extra.setdefault("no_clear_landing", self.paths.no_clear_landing or None)
        extra.setdefault("link", link_fields(st, self.link))
        # the flight's clock: "lockstep" (a function of mission, options and seed) or "wall"
        extra.setdefault("clock", "lockstep" if self.lockstep else "wall")
        # the station's own stalls the watchdog saw (wall clock only; none in lockstep)
        extra.setdefault("station_stalls", self._state.stall_fields())
        extra.setdefault("lockstep_grants", int(getattr(self.link, "lockstep_grants", 0) or 0))
        if self.mission.origin is not None:  # geographic: where local ENU is (resolved)
            o = self.mission.origin
            src = self.mission.origin_source
            extra.setdefault("origin", {"lat": o.lat, "lon": o.lon, "alt": o.alt,
                                        "source": str(src) if src is not None else "mission"})
        # what solved the NMPC: back-end name, its cached library, the cache dir, any warning
        info = getattr(self.controller, "backend_info", None)
        extra.setdefault("solver_backend", None if info is None else info.as_dict())
        if self.plan is not None:
            extra.setdefault("plan", plan_fields(self.plan, self.strict))
        summary, within, reason = write_run_summary(
            self.record,
            self.mission,
            self.safety,
            st,
            str(result),
            reason,
            preflight,
            missed_periods=missed,
            theorem_at_start=self.theorem_at_start,
            time_scale=self.time_scale,
            setpoints_sent=0 if self.link is None else self.link.sent_setpoints,
            changed_params=dict(self.changed_params),
            restored_params=dict(self.restored_params),
            figures=figures,
            **extra,
        )
        with self._state.lock:
            self._state.result, self._state.reason = result, reason
        return summary, within, reason
