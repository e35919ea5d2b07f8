"""A fleet flight as operator commands: :class:`FleetFlight` owns one bundled mock per
``connection = "mock"`` vehicle, one :class:`~gcs.engine.FlightSession` per vehicle (threads,
one process), the shared-horizon board and the separation monitor. ``gcs run FLEET
--headless`` (:func:`gcs.fleet.run.run_fleet`) and the fleet TUI drive the same class.

Commands act on a set of vehicles (default: all) and keep the fleet's rules: take-off and
landing one vehicle at a time in file order (no two vehicles in a take-off or landing column at
once); missions of the vehicles given start together; :meth:`abort` acts on every airborne
vehicle at once (Hold, then land where it stands). On a separation breach the monitor acts on
every airborne vehicle per ``on_separation_loss`` (``hold_all``: pause; ``land_all``: abort).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.frames import ned_to_enu
from controller.nmpc import NmpcController
from gcs.engine import FlightSession, PreflightReport, SessionError
from gcs.engine.types import SessionEvent, SessionSnapshot
from gcs.events import EventKind, Severity
from gcs.fleet.board import FleetController, HorizonBoard
from gcs.fleet.overload import OverloadWatch
from gcs.fleet.schema import Fleet, FleetVehicle, MockDialect, SeparationAction, Yielding
from gcs.link.lockstep import LockstepGroup
from gcs.mission import Mission
from sitl_mock.launcher import MockHandle, spawn_mock, stop_mock

#: Telemetry older than this (wall s; in lockstep vehicle s) is not used by the monitor or
#: the board.
POSITION_MAX_AGE_S = 0.5


class FleetFlight:
    """See the module docstring. Not thread-safe across commands: run one command at a time
    (a UI runs them on one worker thread); :meth:`abort` and :meth:`snapshot` may be called from
    any thread at any time."""

    def __init__(
        self,
        fleet: Fleet,
        run_dir: Path,
        *,
        time_scale: float = 1.0,
        mock_options: dict[str, Any] | None = None,
        on_event: Callable[[str, SessionEvent], None] | None = None,
        lockstep: bool = False,
        step_delay_s: dict[str, float] | None = None,
    ) -> None:
        # lazy: import cycle: gcs.fleet.run imports FleetFlight from here when it is loaded
        from gcs.fleet.run import SeparationMonitor

        self.fleet = fleet
        self.run_dir = Path(run_dir)
        #: lockstep: every vehicle's world advances together, on one fleet clock; the board
        #: commits and the separation is checked at each of its barriers (docs/lockstep.md)
        self.group: LockstepGroup | None = (
            LockstepGroup(on_barrier=self._barrier) if lockstep else None
        )
        self.time_scale = 1.0 if lockstep else float(time_scale)
        self.mock_options = dict(mock_options or {})
        self._on_event = on_event
        self.sessions: dict[str, FlightSession] = {}
        #: each vehicle's controller, once its session built it (``guarded_steps``)
        self.controllers: dict[str, FleetController] = {}
        self.reports: dict[str, PreflightReport] = {}
        self.airborne: set[str] = set()
        self.outcomes: dict[str, Any] = {}
        self.reason = ""
        self.breach = threading.Event()
        self._threads: dict[str, threading.Thread] = {}
        self._stack = contextlib.ExitStack()
        self._lock = threading.Lock()
        self.board = HorizonBoard(
            [v.name for v in fleet.vehicles], self.time_scale, self.position_of,
            priority=fleet.yielding == Yielding.PRIORITY,
            **({} if self.group is None else {"clock": self.group.now_s, "staged": True}),
        )
        self.monitor = SeparationMonitor(fleet, self.position_of, self.board.now, self._breach)
        #: an injected overload (tests, benchmarks): vehicle name -> wall s each step sleeps
        self.step_delay_s = dict(step_delay_s or {})
        unknown = sorted(set(self.step_delay_s) - {v.name for v in fleet.vehicles})
        if unknown:
            raise SessionError(f"step_delay_s: unknown vehicle(s) {unknown}")
        self.overload = OverloadWatch(
            [v.name for v in fleet.vehicles], self._late_steps, self._note, clock=time.monotonic
        )
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "fleet.toml").write_text(fleet.text, encoding="utf-8")

    # ------------------------------------------------------------------ plumbing
    def names(self, names: Iterable[str] | None = None) -> list[str]:
        """The given vehicle names in file order (all when None); unknown names raise."""
        want = None if names is None else set(names)
        known = [v.name for v in self.fleet.vehicles]
        if want is not None and not want <= set(known):
            raise SessionError(f"unknown vehicle(s): {sorted(want - set(known))}")
        return [n for n in known if want is None or n in want]

    def position_of(self, name: str) -> np.ndarray | None:
        """Latest telemetry position (shared ENU m), None if unknown or older than
        ``POSITION_MAX_AGE_S`` (wall s; in lockstep vehicle s)."""
        s = self.sessions.get(name)
        if s is None or s.link is None:
            return None
        st = s.link.telemetry()
        if not st.has_state() or st.lpn_wall is None:
            return None
        if s.link.lockstep:  # the age in the vehicle's own time (the wall's is the machine's)
            age = ((st.vehicle_time_ms or 0) - (st.lpn_time_ms or 0)) / 1000.0
        else:
            age = time.monotonic() - st.lpn_wall
        if age > POSITION_MAX_AGE_S:
            return None
        # the position alone (as state_enu()[0:3], the same floats): the separation monitor
        # asks for every vehicle at every fleet step
        return ned_to_enu(st.pos_ned) + self.fleet.vehicle(name).home

    def _late_steps(self, name: str) -> int:
        """The vehicle's missed deadlines so far (0 before its session exists)."""
        s = self.sessions.get(name)
        return 0 if s is None else s.safety.missed_deadlines

    def _note(self, name: str, kind: EventKind, message: str, severity: Severity) -> None:
        s = self.sessions.get(name)
        if s is not None:
            s.note(kind, message, severity)

    def _barrier(self, _t_ms: float) -> None:
        """Lockstep: every flying thread waits; what they share is made consistent."""
        self.board.commit()
        with contextlib.suppress(Exception):  # a sample may race a closing link
            self.monitor.check()

    def wait_fleet_time(self, seconds: float) -> None:
        """Let ``seconds`` of fleet time pass: wall time scaled, or in lockstep the fleet's
        clock (advanced by the vehicles' own waits; at most ``seconds`` x 20 wall + 10 s)."""
        if self.group is None:
            time.sleep(seconds / self.time_scale)
            return
        end_ms = self.group.reached_ms + seconds * 1000.0
        deadline = time.monotonic() + 20.0 * seconds + 10.0
        while self.group.reached_ms < end_ms and time.monotonic() < deadline:
            time.sleep(0.01)

    def _factory(self, v: FleetVehicle) -> Callable[[Mission], Any]:
        fleet = self.fleet

        def build(mission: Mission) -> Any:
            n_nbr = len(fleet.vehicles) - 1 if fleet.avoidance else 0
            cfg = replace(mission.controller, max_neighbours=n_nbr)
            if self.group is not None:  # lockstep: no wall-clock solve budget (as one vehicle)
                cfg = replace(cfg, deadline_s=None)
            inner = NmpcController(mission.vehicle.model, cfg, list(mission.obstacles))
            fc = FleetController(
                inner, self.board, v.name, v.home, fleet.separation_radius, n_nbr > 0,
                fleet.neighbour_shape, fleet.neighbour_lambda, fleet.min_separation,
                step_delay_s=self.step_delay_s.get(v.name, 0.0),
            )
            self.controllers[v.name] = fc
            return fc

        return build

    def _breach(self, br: Any) -> None:
        fleet = self.fleet
        msg = (
            f"separation lost: {br.pair} {br.distance_m:.2f} m < {fleet.min_separation:g} m; "
            f"{fleet.on_separation_loss}"
        )
        with self._lock:
            self.reason = self.reason or msg
            first = not self.breach.is_set()
            self.breach.set()
        for s in self.sessions.values():
            s.note("separation_breach", msg, "critical")
        if not first:
            return
        for name in list(self.airborne):
            s = self.sessions[name]
            if fleet.on_separation_loss == SeparationAction.LAND_ALL:
                s.abort(reason=msg)
            else:
                s.pause()

    # ------------------------------------------------------------------ commands
    def open(self) -> None:
        """Start the bundled mocks, one session per vehicle, connect and run every preflight
        (raises SessionError naming the first vehicle that fails)."""
        fleet, run_dir = self.fleet, self.run_dir
        flight_s = max(
            v.mission.plan.track_duration_s + v.mission.plan.hold_s for v in fleet.vehicles
        ) + 60.0 * len(fleet.vehicles)
        urls: dict[str, str] = {}
        spawned: list[tuple[str, MockHandle]] = []
        for v in fleet.vehicles:
            if not v.bundled:
                urls[v.name] = v.connection
                continue
            mission_file = run_dir / v.name / "mock" / "mission.toml"
            mission_file.parent.mkdir(parents=True, exist_ok=True)
            mission_file.write_text(v.mission.text, encoding="utf-8")
            opts: dict[str, Any] = {
                "speed": f"{self.time_scale:g}",
                "mission": str(mission_file),
                "instance": v.index,
                "sysid": v.sysid,
                "home_offset": ",".join(f"{c:g}" for c in v.home),
                "log": str(run_dir / v.name / "mock"),
                "duration": f"{max(300.0, 3.0 * flight_s / self.time_scale):.0f}",
            }
            if v.autopilot != MockDialect.PX4:
                opts["autopilot"] = str(v.autopilot)
            if self.group is not None:
                opts["lockstep"] = True
            opts.update(self.mock_options)
            opts.update(v.mock_options)  # this vehicle's own (its file's mock_options)
            try:
                mock = spawn_mock(**opts)
            except (RuntimeError, OSError) as exc:
                raise SessionError(f"{v.name}: bundled sitl-mock did not start: {exc}") from None
            self._stack.callback(stop_mock, mock)
            spawned.append((v.name, mock))
            urls[v.name] = mock.api_url
        # every mock was started before the first is waited for: their start-ups (imports,
        # mostly) overlap instead of running one after another
        for name, mock in spawned:
            try:
                mock.wait_started()
            except RuntimeError as exc:
                raise SessionError(f"{name}: bundled sitl-mock did not start: {exc}") from None
        for v in fleet.vehicles:

            def ev(e: SessionEvent, name: str = v.name) -> None:
                if self._on_event is not None:
                    self._on_event(name, e)

            self.sessions[v.name] = FlightSession(
                v.mission, urls[v.name], run_dir / v.name, time_scale=self.time_scale,
                on_event=ev, controller_factory=self._factory(v), lockstep_group=self.group,
            )
        for s in self.sessions.values():
            s.connect()
        for name, s in self.sessions.items():
            self.reports[name] = s.preflight()
            if not self.reports[name].ok:
                raise SessionError(f"{name}: preflight failed: {self.reports[name].failures()}")
        if self.group is None:  # in lockstep the fleet's barriers run the monitor
            self.monitor.start()
            self.overload.start()  # in lockstep no step is late

    def takeoff(self, names: Iterable[str] | None = None) -> None:
        """Arm and take off each given vehicle on the ground, one after another."""
        for name in self.names(names):
            if self.breach.is_set():
                raise SessionError(f"take-off stopped: {self.reason}")
            if name in self.airborne:
                continue
            s = self.sessions[name]
            s.arm()
            self.airborne.add(name)
            s.takeoff()

    def start_missions(self, names: Iterable[str] | None = None) -> None:
        """Start the given airborne vehicles' missions together (each on its own thread; in
        lockstep at one fleet time)."""
        started = 0
        for name in self.names(names):
            th = self._threads.get(name)
            if name not in self.airborne or (th is not None and th.is_alive()):
                continue

            def fly(n: str = name) -> None:
                try:
                    self.outcomes[n] = self.sessions[n].start_mission()
                except Exception as exc:  # recorded in its events
                    self.outcomes[n] = exc

            th = threading.Thread(target=fly, name=f"fleet-mission-{name}", daemon=True)
            self._threads[name] = th
            started += 1
        if self.group is not None and started:
            threads = [th for th in self._threads.values() if th.ident is None]
            holder = threading.Thread(target=self.group.hold_until, args=(started, 10.0),
                                      daemon=True)
            holder.start()
            while self.group.participants < 1 and holder.is_alive():
                time.sleep(0.001)  # the hold is in place before any mission starts
            for th in threads:
                th.start()
            holder.join(11.0)
            return
        for th in self._threads.values():
            if th.ident is None:
                th.start()

    def missions_running(self) -> bool:
        return any(th.is_alive() for th in self._threads.values())

    def wait_missions(self, stop: Callable[[], bool] | None = None) -> None:
        """Until every started mission ended (or ``stop()`` is True)."""
        while self.missions_running():
            for th in list(self._threads.values()):
                th.join(0.1)
            if stop is not None and stop():
                return

    def land(self, names: Iterable[str] | None = None) -> None:
        """Land the given airborne vehicles one after another (each until landed+disarmed)."""
        for name in self.names(names):
            s = self.sessions[name]
            if name not in self.airborne or not s.snapshot().armed:
                continue
            s.land()
            self.airborne.discard(name)

    def pause(self, names: Iterable[str] | None = None) -> None:
        for name in self.names(names):
            self.sessions[name].pause()

    def resume(self, names: Iterable[str] | None = None) -> None:
        for name in self.names(names):
            self.sessions[name].resume()

    def abort(self, reason: str | None = None) -> None:
        """Every airborne vehicle at once: Hold, then land where it stands (never waits)."""
        for name in list(self.airborne):
            self.sessions[name].abort(reason=reason)

    def wait_landed(self, timeout_s: float = 600.0) -> None:
        """Until no vehicle is armed (abort landings), at most ``timeout_s`` wall s."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and any(
            s.snapshot().armed for s in self.sessions.values()
        ):
            time.sleep(0.1)
        for name, s in self.sessions.items():
            if not s.snapshot().armed:
                self.airborne.discard(name)

    # ------------------------------------------------------------------ views
    def snapshots(self) -> dict[str, SessionSnapshot]:
        return {name: s.snapshot() for name, s in self.sessions.items()}

    def separations(self) -> dict[str, float | None]:
        """Pairwise distance now (m, telemetry), None where unknown."""
        pos = {v.name: self.position_of(v.name) for v in self.fleet.vehicles}
        out: dict[str, float | None] = {}
        for a, b in self.fleet.pairs:
            pa, pb = pos[a.name], pos[b.name]
            out[f"{a.name}-{b.name}"] = (
                None if pa is None or pb is None else float(np.linalg.norm(pa - pb))
            )
        return out

    # ------------------------------------------------------------------ end
    def close(self) -> None:
        """Stop the monitors and every session, then the bundled mocks."""
        self.monitor.stop()
        self.overload.stop()
        for s in self.sessions.values():
            with contextlib.suppress(Exception):
                s.close()
        self._stack.close()
