"""The flight engine: a :class:`FlightSession` actor flying one mission over one MAVLink link,
and the headless :func:`run_mission` driver built on its public API.

Modules, by responsibility: :mod:`~gcs.engine.types` (phases, outcomes, interrupts, events,
reports), :mod:`~gcs.engine.session` (the actor: operator commands, interrupts, snapshots),
:mod:`~gcs.engine.preflight` (a pure function of telemetry + mission),
:mod:`~gcs.engine.procedures` (take-off, OFFBOARD/GUIDED entry, hold, land, abort, through
the vehicle's :mod:`gcs.autopilot` module),
:mod:`~gcs.engine.tracking` (the NMPC loop and its grid arithmetic, estimation around it),
:mod:`~gcs.engine.excitation` (the identification flight),
:mod:`~gcs.engine.clock` (vehicle-time waits), :mod:`~gcs.engine.watchdog` (the stall
watchdog for autopilots without a stream-loss failsafe), :mod:`~gcs.engine.summary` (limit verdict),
:mod:`~gcs.engine.headless` (:func:`run_mission`).
"""

from gcs.engine.headless import run_mission
from gcs.engine.preflight import MissionNumbers, mission_numbers, preflight_report
from gcs.engine.session import FlightSession
from gcs.engine.types import (
    Interrupt,
    Outcome,
    Phase,
    PreflightCheck,
    PreflightReport,
    Result,
    RunResult,
    SessionError,
    SessionEvent,
    SessionSnapshot,
)

__all__ = [
    "FlightSession",
    "Interrupt",
    "MissionNumbers",
    "Outcome",
    "Phase",
    "PreflightCheck",
    "PreflightReport",
    "Result",
    "RunResult",
    "SessionError",
    "SessionEvent",
    "SessionSnapshot",
    "mission_numbers",
    "preflight_report",
    "run_mission",
]
