"""Autopilot specifics (modes, DO_SET_MODE encoding, telemetry streams, the velocity setpoint's
frame and mask, the arm / take-off / external-control sequences, failsafe semantics, parameter
names), one module per autopilot behind :class:`Autopilot`.

The autopilot is detected from ``HEARTBEAT.autopilot`` (MAV_AUTOPILOT: 12 PX4, 3 ArduPilot)
through :func:`autopilot_for`.
"""

from gcs.autopilot.ardupilot import ARDUPILOT
from gcs.autopilot.base import (
    Autopilot,
    Check,
    FlightOps,
    ModeId,
    Prepared,
    TakeoffPlan,
    autopilot_for,
    autopilot_or_default,
    register,
    registered,
)
from gcs.autopilot.px4 import PX4

__all__ = [
    "ARDUPILOT",
    "PX4",
    "Autopilot",
    "Check",
    "FlightOps",
    "ModeId",
    "Prepared",
    "TakeoffPlan",
    "autopilot_for",
    "autopilot_or_default",
    "register",
    "registered",
]
