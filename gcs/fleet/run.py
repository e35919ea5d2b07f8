"""`gcs run FLEET --headless`: fly a fleet end to end through a
:class:`~gcs.fleet.flight.FleetFlight` (one FlightSession per vehicle in this process, threads),
and write one run directory with a subdirectory per vehicle; the separation monitor.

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
import os
import threading
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.engine import Outcome, Result, SessionError
from gcs.engine.types import SessionEvent
from gcs.fleet.flight import FleetFlight
from gcs.fleet.overload import overload_summary
from gcs.fleet.schema import Fleet, SeparationAction, pair_key
from gcs.fleet.tracks import tlog_separation
from gcs.link import LinkError
from gcs.terminal import echo
from mavcommon.guarded_file import write_atomic

#: Wall period of the separation monitor (s).
MONITOR_PERIOD_S = 0.02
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
    its limits, no pair breached the separation and every record is complete."""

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


def run_fleet(
    fleet: Fleet,
    run_dir: Path,
    *,
    time_scale: float = 1.0,
    mock_options: dict[str, Any] | None = None,
    on_event: Callable[[str, SessionEvent], None] | None = None,
    on_flight: Callable[[Any], None] | None = None,
    lockstep: bool = False,
    step_delay_s: dict[str, float] | None = None,
) -> FleetRun:
    """Fly ``fleet`` headless (see the module docstring) through a
    :class:`~gcs.fleet.flight.FleetFlight`; returns the fleet's result and writes
    ``run_dir/<vehicle>/`` (tlog, control.csv, events, summary, mock/) and
    ``run_dir/summary.json``. ``lockstep``: every bundled mock in lockstep, all worlds on one
    fleet clock (the fleet's separation is then the same every run). ``step_delay_s``: an
    injected overload, vehicle name -> wall s each of its steps sleeps first
    (:class:`~gcs.fleet.board.FleetController`)."""
    run_dir = Path(run_dir)
    flight = FleetFlight(fleet, run_dir, time_scale=time_scale, mock_options=mock_options,
                         on_event=on_event, lockstep=lockstep, step_delay_s=step_delay_s)
    if on_flight is not None:
        on_flight(flight)
    results: dict[str, tuple[str, str]] = {
        v.name: (Result.FAILED, "not started") for v in fleet.vehicles
    }
    hold_all = fleet.on_separation_loss == SeparationAction.HOLD_ALL
    try:
        flight.open()
        flight.takeoff()
        flight.start_missions()
        flight.wait_missions(stop=lambda: flight.breach.is_set() and hold_all)
        if flight.breach.is_set() and hold_all:
            # paused missions wait for a resume nobody gives: hold, then land one by one
            flight.wait_fleet_time(max(v.mission.plan.hold_s for v in fleet.vehicles))
        for v in fleet.vehicles:
            if v.name not in flight.airborne:
                continue
            out = flight.outcomes.get(v.name)
            if out == Outcome.COMPLETED and not flight.breach.is_set():
                results[v.name] = (Result.COMPLETED, "mission flown")
            else:
                snap = flight.sessions[v.name].snapshot()
                why = flight.reason or snap.reason or snap.tripped or f"mission ended: {out}"
                results[v.name] = (Result.ABORTED, why)
        if flight.breach.is_set() and not hold_all:
            flight.wait_landed(LAND_WAIT_S)  # land_all: every abort lands by itself
        else:
            landing = [
                v.name for v in fleet.vehicles
                if v.mission.plan.land or results[v.name][0] != Result.COMPLETED
            ]
            flight.land(landing)
        flight.wait_missions()
    except (SessionError, LinkError, RuntimeError) as exc:
        flight.reason = flight.reason or str(exc)
        for name, s in flight.sessions.items():
            s.note("failed", f"fleet run failed: {exc}", "critical")
            results[name] = (
                Result.ABORTED if name in flight.airborne else Result.FAILED, str(exc)
            )
        flight.abort(reason=str(exc))
        flight.wait_landed(LAND_WAIT_S)
    except Exception as exc:
        flight.reason = f"internal error: {exc!r}"
        for name, s in flight.sessions.items():
            s.note("failed", flight.reason + "\n" + traceback.format_exc(), "critical")
            results[name] = (Result.FAILED, flight.reason)
        flight.abort(reason=flight.reason)
        flight.wait_landed(LAND_WAIT_S)
    return finish_fleet(flight, results)


def finish_fleet(flight: Any, results: dict[str, tuple[str, str]]) -> FleetRun:
    """Write every vehicle's summary and the fleet's ``summary.json``, close everything."""
    fleet, run_dir = flight.fleet, flight.run_dir
    flight.monitor.stop()
    flight.overload.stop()
    flight.overload.check()  # the last late steps, said before the sessions close
    vehicle_summaries: dict[str, dict[str, Any]] = {}
    within_all = True
    for name, s in flight.sessions.items():
        res, why = results.get(name, (Result.FAILED, "not flown"))
        summary, within, why = s.write_summary(res, why, flight.reports.get(name))
        vehicle_summaries[name] = summary
        within_all = within_all and within and res == Result.COMPLETED
        results[name] = (res, why)
    flight.close()
    summary = fleet_summary(fleet, run_dir, vehicle_summaries, flight.monitor, flight.reason)
    summary["guarded_steps"] = {
        name: getattr(flight.controllers.get(name), "guarded_steps", None)
        for name in vehicle_summaries
    }
    ok = (
        within_all and not flight.monitor.breaches
        and len(vehicle_summaries) == len(fleet.vehicles)
    )
    flew = any(r[0] != Result.FAILED for r in results.values())
    summary["result"] = "completed" if ok else ("aborted" if flew else "failed")
    summary["reason"] = flight.reason or ("fleet flown" if ok else "a vehicle did not complete")
    summary["overload"] = overload_summary(vehicle_summaries, flight.overload.episodes)
    summary["clock"] = "wall" if flight.group is None else "lockstep"
    cpu = os.times()  # this process alone (the station), not the mocks it started
    summary["station_cpu_s"] = {"user": round(cpu.user, 3), "system": round(cpu.system, 3)}
    if flight.group is not None:
        summary["lockstep_steps"] = flight.group.steps
    records = {name: s.record for name, s in flight.sessions.items()}
    complete = all(r.complete and r.summary_written for r in records.values())
    summary["record"] = {"complete": complete, "incomplete": sorted(
        name for name, r in records.items() if not (r.complete and r.summary_written))}
    text = json.dumps(summary, indent=2) + "\n"
    if not write_atomic(run_dir / "summary.json", text.encode("utf-8")):
        complete = False
        echo(f"gcs: {run_dir / 'summary.json'} not written: the fleet's run directory has no "
             "summary and its record is incomplete", err=True)
    return FleetRun(run_dir, summary, 0 if ok and complete else 1, results)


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
