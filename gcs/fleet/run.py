"""`gcs run FLEET --headless`: fly a fleet end to end, one FlightSession per vehicle in this
process (threads), and write one run directory with a subdirectory per vehicle.

Sequence (no two vehicles ever share a take-off or landing column at once, and homes are at
least the separation radius apart, see ``gcs.fleet.schema``): start one bundled mock per
``connection = "mock"`` vehicle (``--instance i``, ``--home-offset home``); connect and run
the preflight of every vehicle; arm and take off one vehicle after another (the others wait
on the ground or hold at their take-off altitude); start every mission together (fleet
reference time 0) and track, each loop at its own delta, every NMPC seeing the others'
latest predictions (:class:`~gcs.fleet.board.HorizonBoard`); each holds at its end; then
land one vehicle after another.

The separation monitor samples every vehicle's telemetry (shared frame) every
``MONITOR_PERIOD_S`` wall s. Below ``min_separation`` it records a breach and acts once per
flight, on every vehicle: ``hold_all`` pauses every mission (Hold where it stands), waits the
longest ``plan.hold_s`` and lands them one after another; ``land_all`` aborts every vehicle
(Hold, then land where it stands, all at once).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.engine import FlightSession, Outcome, PreflightReport, Result, SessionError
from gcs.engine.types import SessionEvent
from gcs.fleet.board import FleetController, HorizonBoard
from gcs.fleet.schema import Fleet, FleetVehicle, pair_key
from gcs.fleet.tracks import tlog_separation
from gcs.link import LinkError
from gcs.mission import Mission

#: Wall period of the separation monitor (s).
MONITOR_PERIOD_S = 0.02
#: Telemetry older than this (wall s) is not used by the monitor or the board.
POSITION_MAX_AGE_S = 0.5
#: Wall seconds to wait for a landing job (itself bounded by vehicle time).
LAND_WAIT_S = 600.0


@dataclass
class Breach:
    """A pair closer than the limit: distance (m), fleet time (vehicle s), shared positions."""

    pair: str
    distance_m: float
    t_fleet_s: float
    positions: dict[str, list[float]]
    action: str

    def as_dict(self) -> dict[str, Any]:
        return {
            "pair": self.pair,
            "distance_m": round(self.distance_m, 4),
            "t_fleet_s": round(self.t_fleet_s, 3),
            "positions": self.positions,
            "action": self.action,
        }


@dataclass
class FleetRun:
    """The result of a fleet flight: ``exit_code`` 0 only if every vehicle completed within
    its limits and no pair breached the separation."""

    run_dir: Path
    summary: dict[str, Any]
    exit_code: int
    results: dict[str, tuple[str, str]] = field(default_factory=dict)


class SeparationMonitor:
    """Pairwise separation from telemetry (shared frame); acts once on the first breach."""

    def __init__(
        self,
        fleet: Fleet,
        position_of: Callable[[str], np.ndarray | None],
        now: Callable[[], float],
        on_breach: Callable[[Breach], None],
    ) -> None:
        self.fleet = fleet
        self._position_of = position_of
        self._now = now
        self._on_breach = on_breach
        self.min_m: dict[str, float] = {pair_key(a.name, b.name): np.inf for a, b in fleet.pairs}
        self.breaches: list[Breach] = []
        self._in_breach: set[str] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fleet-separation", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)

    def check(self) -> None:
        """One sample of every pair."""
        pos = {v.name: self._position_of(v.name) for v in self.fleet.vehicles}
        for a, b in self.fleet.pairs:
            pa, pb = pos[a.name], pos[b.name]
            if pa is None or pb is None:
                continue
            key = pair_key(a.name, b.name)
            d = float(np.linalg.norm(pa - pb))
            self.min_m[key] = min(self.min_m[key], d)
            if d < self.fleet.min_separation:
                if key not in self._in_breach:
                    self._in_breach.add(key)
                    br = Breach(
                        key,
                        d,
                        self._now(),
                        {a.name: pa.round(3).tolist(), b.name: pb.round(3).tolist()},
                        self.fleet.on_separation_loss,
                    )
                    self.breaches.append(br)
                    self._on_breach(br)
            elif d > self.fleet.min_separation * 1.05:
                self._in_breach.discard(key)

    def _run(self) -> None:
        while not self._stop.wait(MONITOR_PERIOD_S):
            with contextlib.suppress(Exception):  # a sample may race a closing link
                self.check()


def _write_local_mission(v: FleetVehicle, run_dir: Path) -> Path:
    """The vehicle's local-frame mission as a file (what its bundled mock reads)."""
    path = run_dir / v.name / "mock" / "mission.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(v.mission.text, encoding="utf-8")
    return path


def run_fleet(
    fleet: Fleet,
    run_dir: Path,
    *,
    time_scale: float = 1.0,
    mock_options: dict[str, Any] | None = None,
    on_event: Callable[[str, SessionEvent], None] | None = None,
    on_sessions: Callable[[dict[str, FlightSession]], None] | None = None,
) -> FleetRun:
    """Fly ``fleet`` (see the module docstring); returns the fleet's result and writes
    ``run_dir/<vehicle>/`` (tlog, control.csv, events, summary, mock/) and
    ``run_dir/summary.json``."""
    from sitl_mock.launcher import running_mock

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "fleet.toml").write_text(fleet.text, encoding="utf-8")
    sessions: dict[str, FlightSession] = {}
    reports: dict[str, PreflightReport] = {}
    results: dict[str, tuple[str, str]] = {v.name: (Result.FAILED, "not started") for v in
                                           fleet.vehicles}
    airborne: set[str] = set()
    fleet_reason = ""
    breach_event = threading.Event()
    mission_threads: list[threading.Thread] = []
    outcomes: dict[str, Any] = {}

    def position_of(name: str) -> np.ndarray | None:
        s = sessions.get(name)
        if s is None or s.link is None:
            return None
        st = s.link.telemetry()
        if not st.has_state() or st.lpn_wall is None:
            return None
        if time.monotonic() - st.lpn_wall > POSITION_MAX_AGE_S:
            return None
        return st.state_enu()[0:3] + fleet.vehicle(name).home

    board = HorizonBoard(
        [v.name for v in fleet.vehicles], time_scale, position_of,
        priority=fleet.yielding == "priority",
    )

    def factory_for(v: FleetVehicle) -> Callable[[Mission], Any]:
        def build(mission: Mission) -> Any:
            from dataclasses import replace

            from controller.nmpc import NmpcController

            n_nbr = len(fleet.vehicles) - 1 if fleet.avoidance else 0
            cfg = replace(mission.controller, max_neighbours=n_nbr)
            inner = NmpcController(mission.vehicle.model, cfg, list(mission.obstacles))
            return FleetController(
                inner, board, v.name, v.home, fleet.separation_radius, n_nbr > 0,
                fleet.neighbour_shape, fleet.neighbour_lambda,
            )

        return build

    def on_breach(br: Breach) -> None:
        nonlocal fleet_reason
        msg = (
            f"separation lost: {br.pair} {br.distance_m:.2f} m < {fleet.min_separation:g} m; "
            f"{fleet.on_separation_loss}"
        )
        if not fleet_reason:
            fleet_reason = msg
        first = not breach_event.is_set()
        breach_event.set()
        for s in sessions.values():
            s.note("separation_breach", msg, "critical")
        if not first:
            return
        for name, s in sessions.items():
            if name not in airborne:
                continue
            if fleet.on_separation_loss == "land_all":
                s.abort(reason=msg)
            else:
                s.pause()

    monitor = SeparationMonitor(fleet, position_of, board.now, on_breach)

    def fly_mission(name: str) -> None:
        try:
            outcomes[name] = sessions[name].start_mission()
        except Exception as exc:  # recorded in its events; the fleet lands it below
            outcomes[name] = exc

    with contextlib.ExitStack() as stack:
        try:
            urls: dict[str, str] = {}
            flight_s = max(
                v.mission.plan.track_duration_s + v.mission.plan.hold_s for v in fleet.vehicles
            ) + 60.0 * len(fleet.vehicles)
            for v in fleet.vehicles:
                if not v.bundled:
                    urls[v.name] = v.connection
                    continue
                opts: dict[str, Any] = {
                    "speed": f"{time_scale:g}",
                    "mission": str(_write_local_mission(v, run_dir)),
                    "instance": v.index,
                    "sysid": v.sysid,
                    "home_offset": ",".join(f"{c:g}" for c in v.home),
                    "log": str(run_dir / v.name / "mock"),
                    "duration": f"{max(300.0, 3.0 * flight_s / time_scale):.0f}",
                }
                opts.update(mock_options or {})
                mock = stack.enter_context(running_mock(**opts))
                urls[v.name] = mock.api_url
            for v in fleet.vehicles:

                def ev(e: SessionEvent, name: str = v.name) -> None:
                    if on_event is not None:
                        on_event(name, e)

                sessions[v.name] = FlightSession(
                    v.mission,
                    urls[v.name],
                    run_dir / v.name,
                    time_scale=time_scale,
                    on_event=ev,
                    controller_factory=factory_for(v),
                )
            if on_sessions is not None:
                on_sessions(dict(sessions))
            for s in sessions.values():
                s.connect()
            for name, s in sessions.items():
                reports[name] = s.preflight()
                if not reports[name].ok:
                    raise SessionError(f"{name}: preflight failed: {reports[name].failures()}")
            monitor.start()
            for name, s in sessions.items():  # one column at a time
                if breach_event.is_set():
                    break
                s.arm()
                airborne.add(name)
                s.takeoff()
            if not breach_event.is_set():
                for name in sessions:
                    th = threading.Thread(target=fly_mission, args=(name,), daemon=True,
                                          name=f"fleet-mission-{name}")
                    mission_threads.append(th)
                    th.start()
                while any(th.is_alive() for th in mission_threads):
                    for th in mission_threads:
                        th.join(0.1)
                    if breach_event.is_set() and fleet.on_separation_loss == "hold_all":
                        # paused missions wait for a resume nobody gives: land them (below)
                        break
            if breach_event.is_set() and fleet.on_separation_loss == "hold_all":
                hold = max(v.mission.plan.hold_s for v in fleet.vehicles)
                time.sleep(hold / time_scale)
            for v in fleet.vehicles:  # one column at a time
                s = sessions[v.name]
                if v.name not in airborne:
                    continue
                out = outcomes.get(v.name)
                if out == Outcome.COMPLETED and not breach_event.is_set():
                    results[v.name] = (Result.COMPLETED, "mission flown")
                else:
                    snap = s.snapshot()
                    why = fleet_reason or snap.reason or snap.tripped or f"mission ended: {out}"
                    results[v.name] = (Result.ABORTED, why)
                if v.mission.plan.land or results[v.name][0] != Result.COMPLETED:
                    _land(s, fleet.on_separation_loss == "land_all" and breach_event.is_set())
            for th in mission_threads:
                th.join(5.0)
        except (SessionError, LinkError, RuntimeError) as exc:
            fleet_reason = fleet_reason or str(exc)
            for name, s in sessions.items():
                s.note("failed", f"fleet run failed: {exc}", "critical")
                results[name] = (Result.ABORTED if name in airborne else Result.FAILED, str(exc))
                if name in airborne:
                    with contextlib.suppress(Exception):
                        s.abort(reason=str(exc)).result(timeout=LAND_WAIT_S)
        except Exception as exc:
            fleet_reason = f"internal error: {exc!r}"
            for name, s in sessions.items():
                s.note("failed", fleet_reason + "\n" + traceback.format_exc(), "critical")
                results[name] = (Result.FAILED, fleet_reason)
                if name in airborne:
                    with contextlib.suppress(Exception):
                        s.abort(reason=fleet_reason).result(timeout=LAND_WAIT_S)
        finally:
            monitor.stop()
            vehicle_summaries: dict[str, dict[str, Any]] = {}
            within_all = True
            for name, s in sessions.items():
                res, why = results[name]
                summary, within, why = s.write_summary(res, why, reports.get(name))
                vehicle_summaries[name] = summary
                within_all = within_all and within and res == Result.COMPLETED
                results[name] = (res, why)
                s.close()
    summary = fleet_summary(fleet, run_dir, vehicle_summaries, monitor, fleet_reason)
    ok = within_all and not monitor.breaches and len(vehicle_summaries) == len(fleet.vehicles)
    summary["result"] = "completed" if ok else ("aborted" if airborne else "failed")
    summary["reason"] = fleet_reason or ("fleet flown" if ok else "a vehicle did not complete")
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return FleetRun(run_dir, summary, 0 if ok else 1, results)


def _land(s: FlightSession, concurrent: bool) -> None:
    """Land one vehicle and wait for landed+disarmed (an abort's own landing is awaited)."""
    snap = s.snapshot()
    if not snap.armed:
        return
    if concurrent:  # land_all: its abort job lands it; wait until it is down
        deadline = time.monotonic() + LAND_WAIT_S
        while time.monotonic() < deadline and s.snapshot().armed:
            time.sleep(0.1)
        return
    s.land()


def fleet_summary(
    fleet: Fleet,
    run_dir: Path,
    vehicles: dict[str, dict[str, Any]],
    monitor: SeparationMonitor,
    reason: str,
) -> dict[str, Any]:
    """The fleet summary: ``vehicles`` (name -> its summary), ``min_separation_m`` and
    ``pairs`` ("a-b" -> min m) from the tlogs (LOCAL_POSITION_NED + home, whole flight),
    ``separation_limit_m``, ``breaches`` (from the monitor), per-vehicle ``rmse_m``, and the
    monitor's own minima (``pairs_monitor``)."""
    seps = tlog_separation(fleet, run_dir)
    pairs = {k: (None if not np.isfinite(d) else round(d, 4)) for k, (d, _) in seps.items()}
    finite = [d for d in pairs.values() if d is not None]
    return {
        "fleet": fleet.name,
        "vehicles": vehicles,
        "min_separation_m": min(finite) if finite else None,
        "separation_limit_m": fleet.min_separation,
        "separation_radius_m": fleet.separation_radius,
        "avoidance": fleet.avoidance,
        "on_separation_loss": fleet.on_separation_loss,
        "pairs": pairs,
        "breaches": [b.as_dict() for b in monitor.breaches],
        "pairs_monitor": {
            k: (None if not np.isfinite(d) else round(d, 4)) for k, d in monitor.min_m.items()
        },
        "rmse_m": {name: s.get("rmse_m") for name, s in vehicles.items()},
        "missed_periods": {name: s.get("missed_periods") for name, s in vehicles.items()},
        "homes": {v.name: v.home.tolist() for v in fleet.vehicles},
        "sysids": {v.name: v.sysid for v in fleet.vehicles},
        "reason_detail": reason,
        "pair_count": len(list(itertools.combinations(fleet.vehicles, 2))),
    }
