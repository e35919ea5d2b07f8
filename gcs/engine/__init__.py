"""The flight engine: a :class:`FlightSession` actor flying one mission over one MAVLink link,
and the headless :func:`run_mission` driver built on its public API.

Modules, by responsibility: :mod:`~gcs.engine.types` (phases, outcomes, interrupts, events,
reports), :mod:`~gcs.engine.session` (the session's state machine: operator commands,
snapshots), :mod:`~gcs.engine.actor` (the job queue and the control thread),
:mod:`~gcs.engine.interrupts` (how each interrupt is carried out; the abort job),
:mod:`~gcs.engine.state` (the flight's shared figures), :mod:`~gcs.engine.params` (parameters
the autopilot's preflight changed, set back at close),
:mod:`~gcs.engine.preflight` (a pure function of telemetry + mission),
:mod:`~gcs.engine.procedures` (modes, setpoint streams, take-off, OFFBOARD/GUIDED entry, hold,
land, through the vehicle's :mod:`gcs.autopilot` module),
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
    JobInterrupted,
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
    "JobInterrupted",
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
