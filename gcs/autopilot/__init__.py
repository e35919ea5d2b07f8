"""Autopilot specifics at the link level (modes, DO_SET_MODE encoding, telemetry streams,
the velocity setpoint's frame and mask), one module per autopilot behind :class:`Autopilot`.

The autopilot is detected from ``HEARTBEAT.autopilot`` (MAV_AUTOPILOT: 12 PX4, 3 ArduPilot)
through :func:`autopilot_for`. Only PX4 is implemented today.
"""

from gcs.autopilot.base import Autopilot, ModeId, autopilot_for, register
from gcs.autopilot.px4 import PX4

__all__ = ["PX4", "Autopilot", "ModeId", "autopilot_for", "register"]
