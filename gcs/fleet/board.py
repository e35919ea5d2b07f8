"""The fleet's shared horizons: every vehicle's latest NMPC prediction, on one clock, in the
shared frame, and the controller wrapper that reads the others' and publishes its own.

Clock: *fleet time* tau, in vehicle seconds, = (wall monotonic - start) * time_scale; every
mock runs at the same speed factor, so one vehicle-second is the same wall span for all. In
lockstep it is the fleet's common vehicle time (:class:`gcs.link.lockstep.LockstepGroup`).
A prediction published at tau0 with period delta says where the vehicle will be at
tau0 + k delta; another vehicle asks at its own stage times (its step's tau + k * its delta)
and gets the prediction interpolated there (clamped at the ends: held at its last point).
A vehicle with no fresh prediction (holding, taking off, landing, or its loop stalled) is
asked for its latest telemetry position and stands still over the horizon; with neither it
is unknown (an inactive slot)."""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller import frames
from controller.obstacles import ObstacleShape
from controller.reference import Reference
from controller.separation_guard import (
    guard_radii,
    guard_velocity,
    scale_to_box,
    slowest_time_constant,
)

#: Step intervals remembered for the guard's reaction time (:meth:`FleetController.stop_time_s`).
STEP_HISTORY = 20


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
        staged: bool = False,
    ) -> None:
        self.names = list(names)
        #: lockstep: publications wait for :meth:`commit` (the fleet's barrier), so a step
        #: reads what every vehicle published before it, whichever thread runs first
        self.staged = bool(staged)
        self._pending: dict[str, Horizon | None] = {}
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
            hz = Horizon(float(tau0), float(dt), pos)
            if self.staged:
                self._pending[name] = hz
            else:
                self._horizons[name] = hz

    def withdraw(self, name: str) -> None:
        """Forget ``name``'s prediction (it stopped tracking)."""
        with self._lock:
            if self.staged:
                self._pending[name] = None
            else:
                self._horizons.pop(name, None)

    def commit(self) -> None:
        """Staged board: make the publications and withdrawals since the last commit seen."""
        with self._lock:
            for name, hz in self._pending.items():
                if hz is None:
                    self._horizons.pop(name, None)
                else:
                    self._horizons[name] = hz
            self._pending.clear()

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
    publishes). Everything else is the wrapped controller's (``model``, ``step`` record).

    With ``avoidance`` and a ``min_separation`` (m), every command goes through the separation
    guard (:mod:`controller.separation_guard`) against the neighbours where the board says they
    are now: the NMPC's in :meth:`step`, inside the stopping envelope of each neighbour; a
    fallback (the NMPC's own, here, and the tracking loop's - a missed deadline, a controller
    error - through :meth:`guard_fallback`) also inside ``radius`` (r_s), since it has no
    neighbour term at all. ``guarded_steps`` counts the commands the guard changed; a step
    record whose command it changed has ``+guarded`` appended to its ``constraint``.

    ``step_delay_s`` (wall s, default 0) is an injected overload for tests and benchmarks:
    each step first sleeps that long, so this vehicle's loop runs late as on a machine that
    cannot keep up (its other threads and the other vehicles are not slowed)."""

    def __init__(
        self,
        inner: Any,  # controller.nmpc.NmpcController
        board: HorizonBoard,
        name: str,
        home: np.ndarray,
        radius: float,
        avoidance: bool,
        shape: ObstacleShape | str = ObstacleShape.SPHERE,
        lam: float | None = None,
        min_separation: float | None = None,
        step_delay_s: float = 0.0,
    ) -> None:
        self.inner = inner
        self.step_delay_s = max(0.0, float(step_delay_s))
        self.model = inner.model
        self.board = board
        self.name = name
        self.home = np.asarray(home, dtype=float)
        self.delta = float(inner.config.delta)
        self.radius = float(radius)
        self.horizontal = shape == ObstacleShape.CYLINDER
        self.avoidance = bool(avoidance)
        self.min_separation = min_separation
        self.guarded_steps = 0
        self._tau_velocity_s = 0.0
        if avoidance and min_separation is not None:
            self._tau_velocity_s = slowest_time_constant(self.model.S)
        self._intervals: collections.deque[float] = collections.deque(maxlen=STEP_HISTORY)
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
        if self.step_delay_s > 0.0:
            time.sleep(self.step_delay_s)
        now = self.board.now()
        if self._tau > 0.0:
            self._intervals.append(now - self._tau)
        self._tau = now
        self._t = float(t)
        rec = self.inner.step(x, t, reference, ref_batch=ref_batch, wind_enu=wind_enu)
        if hasattr(rec, "u"):  # a fallback's prediction is the fallback's: published
            floor = self.radius if getattr(rec, "fallback", False) else 0.0
            guarded, changed = self._guard(x, rec.u, floor)
            if changed:
                rec.u = guarded
                rec.guarded = True
        pred = np.asarray(rec.predicted_states, dtype=float)[:, 0:3]
        if np.all(np.isfinite(pred)):
            self.board.publish(self.name, self._tau, pred + self.home, self.delta)
        return rec

    def guard_fallback(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The loop's fallback command ``u`` (4,: body FLU m/s, yaw rate rad/s), flown instead
        of the step's NMPC solution, at the local state ``x`` (8,): guarded inside both the
        stopping envelope and ``radius`` of every neighbour (class docstring). The prediction
        this step published is withdrawn (it is not what is flown): until the next step the
        others see this vehicle where its telemetry says it is. Without the guard ``u`` as
        given."""
        self.board.withdraw(self.name)
        return self._guard(x, u, self.radius)[0]

    def stop_time_s(self) -> float:
        """tau + 2 * the longest of the last ``STEP_HISTORY`` step intervals (vehicle s, at
        least delta): a loop that runs late reacts late, and its envelope widens for it."""
        lag = max([self.delta, *self._intervals])
        return self._tau_velocity_s + 2.0 * lag

    def _guard(
        self, x: np.ndarray, u: np.ndarray, floor_m: float
    ) -> tuple[np.ndarray, bool]:
        """(``u`` guarded against the neighbours now, each inside max(its stopping envelope,
        ``floor_m``), rescaled into the box if the guard left it; whether it changed)."""
        u = np.asarray(u, dtype=float)
        if not self.avoidance or self.min_separation is None:
            return u, False
        if not (np.all(np.isfinite(x[0:7])) and np.all(np.isfinite(u))):
            return u, False
        now = self.board.now()
        look = max(self.delta, 1e-3)
        nbrs = self.board.neighbours(self.name, np.array([now, now + look]))
        q, q_vel = nbrs[:, 0, :], (nbrs[:, 1, :] - nbrs[:, 0, :]) / look
        psi = float(x[3])
        p = x[0:3] + self.home
        radii = guard_radii(
            p, frames.body_to_world_enu(x[4:7], psi), q, q_vel, self.min_separation,
            self.stop_time_s(), horizontal=self.horizontal,
        )
        v_world = frames.body_to_world_enu(u[0:3], psi)
        guarded, n_near = guard_velocity(
            v_world, p, q, np.maximum(radii, floor_m), self.horizontal
        )
        if n_near == 0 or np.array_equal(guarded, v_world):
            return u, False
        out = u.copy()
        out[0:3] = scale_to_box(frames.world_to_body_enu(guarded, psi), self.model.u_max[0:3])
        self.guarded_steps += 1
        return out, True

    def __getattr__(self, item: str) -> Any:
        return getattr(self.inner, item)
