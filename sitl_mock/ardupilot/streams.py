"""ArduCopter's telemetry streams: the SRn_* stream groups of each link (the rate of a group of
messages, in Hz of simulated time), REQUEST_DATA_STREAM setting them, SET_MESSAGE_INTERVAL
overriding single messages, and which messages wait for the EKF's position.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from .. import vehicle as V
from ..telemetry import (
    ATTITUDE,
    BATTERY_STATUS,
    GLOBAL_POSITION_INT,
    GPS_GLOBAL_ORIGIN,
    GPS_RAW_INT,
    HEARTBEAT,
    HOME_POSITION,
    LOCAL_POSITION_NED,
    SYS_STATUS,
    SYSTEM_TIME,
    VFR_HUD,
)

if TYPE_CHECKING:
    from ..links import Link
    from ..params import ParamStore
    from .vehicle import CopterVehicle

#: Stream groups (SRn_<group>) -> message ids the mock has in them.
STREAM_GROUPS: dict[str, tuple[int, ...]] = {
    "EXT_STAT": (SYS_STATUS, GPS_RAW_INT),
    "POSITION": (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),
    "EXTRA1": (ATTITUDE,),
    "EXTRA2": (VFR_HUD,),
    "EXTRA3": (SYSTEM_TIME, BATTERY_STATUS),
}
#: MAV_DATA_STREAM id (REQUEST_DATA_STREAM) -> group.
DATA_STREAMS: dict[int, str] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: "EXT_STAT",
    mavlink.MAV_DATA_STREAM_POSITION: "POSITION",
    mavlink.MAV_DATA_STREAM_EXTRA1: "EXTRA1",
    mavlink.MAV_DATA_STREAM_EXTRA2: "EXTRA2",
    mavlink.MAV_DATA_STREAM_EXTRA3: "EXTRA3",
}
#: Default SRn_* rates (Hz): slow, as on a fresh ArduCopter; a GCS asks for what it needs.
SR_DEFAULTS = {"EXT_STAT": 2, "POSITION": 2, "EXTRA1": 4, "EXTRA2": 4, "EXTRA3": 2}
#: Links with their own SRn_* set (link i uses SR<min(i, N-1)>).
SR_LINKS = 3


class StreamGroups:
    """The stream half of :class:`sitl_mock.ardupilot.ArduPilotDialect` (a mixin): the
    dialect's ``links``, ``params`` (the SRn_* values), ``vehicle`` (its clock) and
    ``explicit`` (per link index: message ids with an explicit SET_MESSAGE_INTERVAL)."""

    vehicle: CopterVehicle | None
    links: list[Link]
    params: ParamStore | None
    explicit: dict[int, set[int]]

    def default_rates(self, kind: str) -> dict[int, float]:
        return {HEARTBEAT: 1.0}

    def setup_links(self, links: list[Link], params: ParamStore) -> None:
        self.links = links
        self.params = params
        for link in links:
            self.explicit[link.index] = set()
            self._apply_groups(link)
        params.listeners.append(self._on_param)

    def _sr(self, link: Link) -> int:
        return min(link.index, SR_LINKS - 1)

    def _apply_groups(self, link: Link) -> None:
        """Stream table of ``link`` from its SRn_* rates (explicit intervals kept)."""
        assert self.params is not None
        t = self.vehicle.t if self.vehicle is not None else 0.0
        n = self._sr(link)
        for group, ids in STREAM_GROUPS.items():
            rate = float(self.params[f"SR{n}_{group}"])
            interval = 1.0 / rate if rate > 0 else 0.0
            for msg_id in ids:
                link.default_intervals[msg_id] = interval
                if msg_id in self.explicit.get(link.index, set()):
                    continue
                if link.intervals.get(msg_id, 0.0) != interval:
                    link.intervals[msg_id] = interval
                    link.next_due[msg_id] = t

    def _on_param(self, name: str, value: float) -> None:
        if name.startswith("SR") and "_" in name:
            for link in self.links:
                if name.startswith(f"SR{self._sr(link)}_"):
                    self._apply_groups(link)

    def interval_set(self, link: Link, msg_id: int, interval_us: float) -> None:
        """0 gives the message back to its stream group; anything else overrides it."""
        explicit = self.explicit.setdefault(link.index, set())
        if interval_us == 0:
            explicit.discard(msg_id)
        else:
            explicit.add(msg_id)

    def request_data_stream(self, link: Link, stream_id: int, rate_hz: float,
                            start: bool) -> None:
        """Sets SRn_<group> of ``link`` (all groups for MAV_DATA_STREAM_ALL) to the rate
        (0 when stopping), as ArduPilot does; unknown stream ids are ignored."""
        assert self.params is not None
        rate = int(np.clip(rate_hz if start and math.isfinite(rate_hz) else 0, 0, 50))
        if stream_id == mavlink.MAV_DATA_STREAM_ALL:
            groups = list(STREAM_GROUPS)
        elif stream_id in DATA_STREAMS:
            groups = [DATA_STREAMS[stream_id]]
        else:
            return
        n = self._sr(link)
        for group in groups:
            self.params.set(f"SR{n}_{group}", rate)
        return True

    def message_available(self, v: V.Vehicle, msg_id: int) -> bool:
        """No position (LOCAL_POSITION_NED, HOME_POSITION, GPS_GLOBAL_ORIGIN) before the EKF
        has GPS."""
        if msg_id in (LOCAL_POSITION_NED, HOME_POSITION, GPS_GLOBAL_ORIGIN):
            return bool(getattr(v, "ekf_ready", True))
        return True
