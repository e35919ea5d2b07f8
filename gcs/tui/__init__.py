"""Textual terminal ground station (`gcs fly`): panels, plots, operator keys.

The UI never runs the control loop: it drives a :class:`gcs.engine.FlightSession` in a child
process through :class:`gcs.tui.session.SessionAdapter` and polls its latest snapshot.
"""

from __future__ import annotations

__all__ = ["GroundStationApp"]


def __getattr__(name: str):  # lazy: importing gcs.tui must not import textual
    if name == "GroundStationApp":
        from gcs.tui.app import GroundStationApp

        return GroundStationApp
    raise AttributeError(name)
