"""The fleet's shared horizons: every vehicle's latest NMPC prediction, on one clock, in the
shared frame, and the controller wrapper that reads the others' and publishes its own.

Clock: *fleet time* tau, in vehicle seconds, = (wall monotonic - start) * time_scale; every
mock runs at the same speed factor, so one vehicle-second is the same wall span for all.
A prediction published at tau0 with period delta says where the vehicle will be at
tau0 + k delta; another vehicle asks at its own stage times (its step's tau + k * its delta)
and gets the prediction interpolated there (clamped at the ends: held at its last point).
A vehicle with no fresh prediction (holding, taking off, landing, or its loop stalled) is
asked for its latest telemetry position and stands still over the horizon; with neither it
is unknown (an inactive slot)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.reference import Reference


@dataclass(frozen=True)
class Horizon:
    """One published prediction: positions (K, 3) shared ENU m at tau0 + k * dt (s)."""

    tau0: float
    dt: float
    positions: np.ndarray

    def at(self, taus: np.ndarray) -> np.ndarray:
        """Positions (n, 3) at fleet times ``taus`` (linear, clamped to the horizon)."""
        k = np.arange(len(self.positions)) * self.dt + self.tau0
        return np.stack([np.interp(taus, k, self.positions[:, i]) for i in range(3)], axis=1)


class HorizonBoard:
    """Thread-safe board of the vehicles' latest predictions (see the module docstring).

    ``position_of(name)``: the vehicle's latest position from telemetry, shared frame (3,),
    or None when unknown/stale; used when its prediction is older than ``ttl_s`` vehicle
    seconds or absent."""

    def __init__(
        self,
        names: list[str],
        time_scale: float,
        position_of: Callable[[str], np.ndarray | None],
        ttl_s: float = 0.3,
        priority: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.names = list(names)
        self._clock = clock
        self.priority = bool(priority)
        self.time_scale = float(time_scale)
        self.ttl_s = float(ttl_s)
        self._position_of = position_of
        self._lock = threading.Lock()
        self._horizons: dict[str, Horizon] = {}
        self._t0 = clock()

    def now(self) -> float:
        """Fleet time (vehicle s): wall seconds since the board was made, times time_scale."""
        return (self._clock() - self._t0) * self.time_scale

    def publish(self, name: str, tau0: float, positions: np.ndarray, dt: float) -> None:
        """Store ``name``'s prediction: ``positions`` (K, 3) shared ENU m at tau0 + k dt."""
        pos = np.array(positions, dtype=float, copy=True).reshape(-1, 3)
        with self._lock:
            self._horizons[name] = Horizon(float(tau0), float(dt), pos)

    def withdraw(self, name: str) -> None:
        """Forget ``name``'s prediction (it stopped tracking)."""
        with self._lock:
            self._horizons.pop(name, None)

    def horizon(self, name: str) -> Horizon | None:
        with self._lock:
            return self._horizons.get(name)

    def neighbours(self, me: str, taus: np.ndarray) -> np.ndarray:
        """Every other vehicle's position (n - 1, len(taus), 3), shared ENU m, at fleet times
        ``taus``; NaN rows where it is unknown. With ``priority`` only the vehicles before
        ``me`` in the fleet's order are given (the rest of the rows are NaN): each vehicle
        yields to those listed before it, and they do not react to it."""
        taus = np.asarray(taus, dtype=float)
        now = self.now()
        out = np.full((len(self.names) - 1, len(taus), 3), np.nan)
        with self._lock:
            horizons = dict(self._horizons)
        j = 0
        mine = self.names.index(me)
        for i, name in enumerate(self.names):
            if name == me:
                continue
            if self.priority and i > mine:
                j += 1
                continue
            hz = horizons.get(name)
            if hz is not None and now - hz.tau0 <= self.ttl_s:
                out[j] = hz.at(taus)
            else:
                p = self._position_of(name)
                if p is not None:
                    out[j] = np.asarray(p, dtype=float)[None, 0:3]
            j += 1
        return out


class FleetController:
    """An NMPC controller flying one fleet vehicle: before each step it points the NMPC's
    neighbour slots at the others' predictions (``board``, shifted to this step's stage times
    and converted to this vehicle's local frame); after it, it publishes this vehicle's
    prediction (shared frame). ``avoidance`` False: the NMPC has no neighbour slots (it still
    publishes). Everything else is the wrapped controller's (``model``, ``step`` record)."""

    def __init__(
        self,
        inner: Any,  # controller.nmpc.NmpcController
        board: HorizonBoard,
        name: str,
        home: np.ndarray,
        radius: float,
        avoidance: bool,
        shape: str = "sphere",
        lam: float | None = None,
    ) -> None:
        self.inner = inner
        self.model = inner.model
        self.board = board
        self.name = name
        self.home = np.asarray(home, dtype=float)
        self.delta = float(inner.config.delta)
        self._tau = 0.0
        self._t = 0.0
        if avoidance:
            inner.set_neighbours(self._source, radius, shape, lam)

    def _source(self, ts: np.ndarray) -> np.ndarray:
        taus = self._tau + (np.asarray(ts, dtype=float) - self._t)
        return self.board.neighbours(self.name, taus) - self.home

    def step(
        self, x: np.ndarray, t: float, reference: Reference, ref_batch: Any = None,
        wind_enu: Any = None,
    ) -> Any:
        """One NMPC step at the local state ``x`` and reference time ``t`` (s); ``ref_batch``
        and ``wind_enu`` go to the NMPC as given (``NmpcController.step``)."""
        self._tau = self.board.now()
        self._t = float(t)
        rec = self.inner.step(x, t, reference, ref_batch=ref_batch, wind_enu=wind_enu)
        pred = np.asarray(rec.predicted_states, dtype=float)[:, 0:3]
        if np.all(np.isfinite(pred)):
            self.board.publish(self.name, self._tau, pred + self.home, self.delta)
        return rec

    def __getattr__(self, item: str) -> Any:
        return getattr(self.inner, item)
