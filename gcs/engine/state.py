"""The flight's shared mutable state, and the one telemetry predicate every layer asks.

:class:`FlightState` is written by the session's control thread (procedures, the tracking
loop) and read from any thread (UI snapshots, the stream watchdog, the summary): hold its
lock to read or write several figures consistently. Times: vehicle time in ms where named
``_ms``, reference time in s, ``beat_wall`` in ``time.monotonic()`` s.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from gcs.engine.types import Phase, Result
from gcs.link import TelemetryState, mavlink


def landed_disarmed(st: TelemetryState) -> bool:
    """On the ground (EXTENDED_SYS_STATE) and disarmed (HEARTBEAT)."""
    return st.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND and not st.armed


class FlightState:
    """The flight's mutable figures, shared between the control thread (writes) and any
    reader (snapshots). Hold :attr:`lock` to read or write several consistently."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.phase = Phase.IDLE
        self.steps = 0
        self.missed_periods = 0
        self.t_ref = 0.0  # reference time reached (s)
        self.t_offset_s = 0.0  # vehicle time (s) of reference t = 0 (moves on pause)
        self.last_step: Any = None  # controller.nmpc.StepRecord
        self.last_u_sent: np.ndarray | None = None
        self.wind_estimate: np.ndarray | None = None  # tracking loop's observer, ENU m/s
        self.solve_ms: list[float] = []
        #: vehicle time (ms, the latest telemetry's) of the last setpoint sent while a stream
        #: runs (None: no stream running); the watchdog reads it
        self.stream_send_vehicle_ms: float | None = None
        self.result: Result | None = None
        self.reason = ""
        self.beat_wall = time.monotonic()  # last sign of life of the control thread
        #: the station's own stalls, as the watchdog saw them (wall clock only): (the
        #: monotonic wall time it ended, its length in wall s), oldest first
        self.stalls: list[tuple[float, float]] = []
        #: monotonic wall time of the watchdog's latest look (a stall ended before it is in
        #: :attr:`stalls`)
        self.watchdog_wall = 0.0

    def watchdog_looked_after(self, wall: float, timeout_s: float) -> bool:
        """Wait (polling, at most ``timeout_s`` wall s) until the watchdog has looked after
        monotonic wall time ``wall``: every station stall ended before then is recorded."""
        deadline = time.monotonic() + timeout_s
        while self.watchdog_wall <= wall:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
        return True

    def stall_since(self, wall: float) -> tuple[float, float] | None:
        """The longest station stall that ended after monotonic wall time ``wall``: (end,
        length s), or None."""
        with self.lock:
            after = [st for st in self.stalls if st[0] > wall]
        return max(after, key=lambda st: st[1]) if after else None

    def stall_fields(self) -> dict[str, Any]:
        """summary.json ``station_stalls``: ``count``, ``max_wall_s``, ``total_wall_s``."""
        with self.lock:
            gaps = [g for _end, g in self.stalls]
        return {"count": len(gaps), "max_wall_s": round(max(gaps), 3) if gaps else 0.0,
                "total_wall_s": round(sum(gaps), 3)}

    def beat(self) -> None:
        """The control thread made progress (a period, a wait tick)."""
        self.beat_wall = time.monotonic()

    def set_reason(self, reason: str) -> None:
        """Keep the first reason given."""
        with self.lock:
            self.reason = self.reason or reason
