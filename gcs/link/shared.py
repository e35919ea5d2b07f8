"""One vehicle link kept open across flights: what a ground station does between missions
(the MAVLink connection stays up; each flight gets its own record).

:class:`SharedLink` owns one started :class:`~gcs.link.vehicle.VehicleLink`; its
:meth:`SharedLink.factory` is a :data:`gcs.engine.session.LinkFactory` that gives each
:class:`~gcs.engine.session.FlightSession` a :class:`FlightLink` view of it. A view:

- records the link's frames (both directions) into the flight's own tlog from its creation
  until it is closed (:meth:`VehicleLink.switch_tlog`), and sends the link's events to the
  flight's callback only;
- counts from its creation: ``sent_setpoints``, ``lockstep_grants``, ``receive_errors`` and
  the ``messages`` / ``invalid_count`` of :meth:`FlightLink.telemetry` (what a flight's summary
  reports); every other attribute is the link's own;
- on ``close()`` ends the flight's tlog and detaches, leaving the link open (and in lockstep,
  engaged: the vehicle's world stays on this station's grants, so the next flight goes on from
  the vehicle time where the last one stopped).

A lockstep vehicle advertises lockstep once, before its first grant, and is never engaged
again by a fresh link; a wall-clock vehicle would see a gap in the station's HEARTBEATs between
two links. Keeping the one link avoids both.
"""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path
from typing import Any

from gcs.link.telemetry import TelemetryState
from gcs.link.vehicle import EventCallback, VehicleLink


class SharedLink:
    """A :class:`VehicleLink` on ``url`` (``time_scale``, ``lockstep``, ``signing_key`` as for
    the link), started at construction and closed by :meth:`close`; one :class:`FlightLink`
    view at a time (:meth:`factory`)."""

    def __init__(self, url: str, *, time_scale: float = 1.0, lockstep: bool = False,
                 signing_key: bytes | None = None) -> None:
        self.url = url
        self.link = VehicleLink(url, signing_key=signing_key, time_scale=time_scale,
                                lockstep=lockstep)
        self._lock = threading.Lock()
        self._view: FlightLink | None = None
        self.link.start()

    def factory(self, url: str, *, tlog_path: str | Path | None = None,
                on_event: EventCallback | None = None, **_options: Any) -> FlightLink:
        """A :data:`~gcs.engine.session.LinkFactory`: the view for the next flight (its tlog
        at ``tlog_path``, its events to ``on_event``). The link's own options (signing key,
        time scale, lockstep) were fixed at construction and ``_options`` are not applied.
        ValueError for another ``url``, or while the previous flight's view is open."""
        if url != self.url:
            raise ValueError(f"shared link is on {self.url}, not {url}")
        with self._lock:
            if self._view is not None and not self._view.closed:
                raise ValueError("the previous flight's link view is still open")
            self._view = FlightLink(self, tlog_path, on_event)
            return self._view

    def _detach(self, view: FlightLink) -> None:
        with self._lock:
            if self._view is view:
                self.link.switch_tlog(None)
                self.link.set_event_callback(None)

    def close(self) -> None:
        """Close the link (and the open view's tlog)."""
        self.link.close()


class FlightLink:
    """One flight's view of a :class:`SharedLink` (see the module docstring)."""

    def __init__(self, shared: SharedLink, tlog_path: str | Path | None,
                 on_event: EventCallback | None) -> None:
        link = shared.link
        self._shared, self._link = shared, link
        self.closed = False
        link.switch_tlog(tlog_path)
        link.set_event_callback(on_event)
        st = link.telemetry()
        self._base = {
            "sent_setpoints": link.sent_setpoints,
            "lockstep_grants": link.lockstep_grants,
            "receive_errors": link.receive_errors,
            "messages": st.messages,
            "invalid_count": st.invalid_count,
        }

    def __getattr__(self, name: str) -> Any:
        return getattr(self._link, name)

    @property
    def tlog(self) -> Any:
        """The flight's tlog writer (None when it has none)."""
        return self._link.tlog

    @property
    def sent_setpoints(self) -> int:
        """Setpoints sent since this view was created."""
        return self._link.sent_setpoints - self._base["sent_setpoints"]

    @property
    def lockstep_grants(self) -> int:
        """Lockstep grants sent since this view was created."""
        return self._link.lockstep_grants - self._base["lockstep_grants"]

    @property
    def receive_errors(self) -> int:
        """Frames whose decoding raised since this view was created."""
        return self._link.receive_errors - self._base["receive_errors"]

    def telemetry(self) -> TelemetryState:
        """The link's telemetry, ``messages`` and ``invalid_count`` counted from this view's
        creation."""
        st = self._link.telemetry()
        return dataclasses.replace(
            st, messages=st.messages - self._base["messages"],
            invalid_count=st.invalid_count - self._base["invalid_count"])

    def start(self) -> None:
        """Nothing to start: the shared link runs already."""

    def close(self) -> None:
        """End the flight's tlog and detach its event callback; the link stays open."""
        if not self.closed:
            self.closed = True
            self._shared._detach(self)
