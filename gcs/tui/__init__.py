"""Textual terminal ground station (`gcs fly`): panels, plots, operator keys.

The UI never runs the control loop: it drives a :class:`gcs.engine.FlightSession` in a child
process through :class:`gcs.tui.session.SessionAdapter`, whose state and events reach the app as
typed messages (:mod:`gcs.tui.messages`).
"""

from __future__ import annotations

__all__ = ["GroundStationApp"]


def __getattr__(name: str):  # PEP 562: GroundStationApp on first use
    if name == "GroundStationApp":
        # lazy: Textual only for the app; the flight child imports gcs.tui's other modules
        from gcs.tui.app import GroundStationApp

        return GroundStationApp
    raise AttributeError(name)
