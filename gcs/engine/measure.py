"""Whole-flight measurement: clearance, geofence, altitude and u_max from arming to disarm,
per flight phase, from what went over the wire.

Source: the flight's own ``telemetry.tlog`` (both directions, every frame with its wall-clock
reception/send time, :mod:`mavcommon.tlog`). Every LOCAL_POSITION_NED the vehicle reported
that the link would apply (finite, within the bounds of :func:`gcs.link.telemetry.field_problem`,
``time_boot_ms`` not going backwards) is one state sample; every SET_POSITION_TARGET_LOCAL_NED
the station sent is one setpoint (converted back to the paper frame with
``controller.frames.body_ned_setpoint_to_command``). Refused state frames are counted, never
measured.

Phases (:data:`FLIGHT_PHASES`) come from the :class:`PhaseTimeline` the session keeps: each
entry is the wall-clock time (``time.time()``, the tlog's clock) a phase began; a sample
belongs to the phase active at its tlog time. The measured window is from the first entry
(arming) to :meth:`PhaseTimeline.end` (landed and disarmed) or the end of the tlog. ``abort``
is sticky: once an abort began, everything until the end is the abort (its hold, its route,
its landing).

Geofence and altitude: the station's rule (:func:`gcs.safety.fence_out`): heights from the
ground the estimate had at arming (the window's first sample, when the vehicle then reported
ON_GROUND; else 0), the floor not a breach while EXTENDED_SYS_STATE says ON_GROUND or LANDING.

Frames: positions ENU m from the vehicle's local origin (home), clearance to each obstacle's
*physical* surface (m, negative inside); inputs u = [u_x, u_y, u_z, u_psi] (m/s, rad/s).
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from controller.frames import body_ned_setpoint_to_command, ned_to_enu
from gcs.link.telemetry import field_problem
from gcs.link.wire import mavutil  # MAVLink 2, set up once for the station
from gcs.safety import fence_out as safety_fence_out
from gcs.safety import ground_reference

if TYPE_CHECKING:
    from gcs.mission import Mission

#: The phases of a flight as measured and reported (summary.json ``phases``).
FLIGHT_PHASES = ("takeoff", "transit", "tracking", "hold", "landing", "abort")
#: Engine phases (:class:`gcs.engine.types.Phase` values) -> measured phase (None: no change).
ENGINE_TO_FLIGHT: dict[str, str | None] = {
    "armed": "takeoff",
    "takeoff": "takeoff",
    "ready": "hold",
    "prestream": None,  # keeps the phase it continues (take-off, hold before tracking)
    "tracking": "tracking",
    "paused": "hold",
    "hold": "hold",
    "landing": "landing",
}
#: Float32 rounding allowed on a setpoint read back from the wire (relative).
WIRE_RTOL = 1e-6
#: The station's MAVLink system id (frames from it are setpoints, not telemetry).
GCS_SYSID = 255
#: The ground (z = 0 +- this, m) is inside the geofence for the measurement even where the
#: geofence floor is at 0: a vehicle standing on it reports a little estimator noise.
GROUND_TOL_M = 0.1
#: MAV_LANDED_STATE_ON_GROUND
ON_GROUND = 1


@dataclass
class _Entry:
    wall: float
    phase: str | None  # None: the end of the measured window
    t_vehicle_s: float | None


class PhaseTimeline:
    """When each flight phase began (wall clock ``time.time()`` and vehicle time). Thread-safe.

    :meth:`engine_phase` maps the engine's phase changes (:data:`ENGINE_TO_FLIGHT`);
    :meth:`enter` sets a phase explicitly (``transit``, ``abort``, ...). Nothing is recorded
    before the first ``takeoff`` (arming); ``abort`` is sticky until :meth:`end`."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._entries: list[_Entry] = []
        self._pinned = False

    @property
    def current(self) -> str | None:
        with self._lock:
            return self._entries[-1].phase if self._entries else None

    @property
    def started(self) -> bool:
        with self._lock:
            return bool(self._entries)

    def enter(self, phase: str, t_vehicle_s: float | None = None) -> None:
        """Phase ``phase`` (one of :data:`FLIGHT_PHASES`) begins now."""
        if phase not in FLIGHT_PHASES:
            raise ValueError(f"unknown flight phase {phase!r}")
        with self._lock:
            if not self._entries and phase != "takeoff":
                return  # not armed yet: nothing is measured
            if self._entries:
                last = self._entries[-1].phase
                if last == phase or last == "abort" or last is None:
                    return
            self._entries.append(_Entry(time.time(), phase, t_vehicle_s))

    def pin(self, phase: str | None, t_vehicle_s: float | None = None) -> None:
        """Enter ``phase`` and ignore the engine's phase changes until ``pin(None)`` (a route
        flown through the engine's pre-stream/tracking/hold procedures)."""
        if phase is not None:
            self.enter(phase, t_vehicle_s)
        with self._lock:
            self._pinned = phase is not None

    def engine_phase(self, name: str, t_vehicle_s: float | None = None) -> None:
        """The engine entered phase ``name`` (a :class:`gcs.engine.types.Phase` value)."""
        if name == "landed":
            self.end(t_vehicle_s)
            return
        with self._lock:
            if self._pinned:
                return
        mapped = ENGINE_TO_FLIGHT.get(name)
        if mapped is not None:
            self.enter(mapped, t_vehicle_s)

    def end(self, t_vehicle_s: float | None = None) -> None:
        """The measured window ends now (landed and disarmed)."""
        with self._lock:
            if self._entries and self._entries[-1].phase is not None:
                self._entries.append(_Entry(time.time(), None, t_vehicle_s))

    def phase_at(self, wall: float) -> str | None:
        """The phase active at wall time ``wall`` (None outside the window)."""
        with self._lock:
            walls = [e.wall for e in self._entries]
            i = bisect.bisect_right(walls, wall) - 1
            return None if i < 0 else self._entries[i].phase

    def as_list(self) -> list[dict[str, Any]]:
        """[{phase, t_vehicle_s, wall_utc}] in order; phase None marks the window's end."""
        with self._lock:
            return [
                {
                    "phase": e.phase if e.phase is not None else "end",
                    "t_vehicle_s": e.t_vehicle_s,
                    "wall_utc": datetime.fromtimestamp(e.wall, UTC).isoformat(
                        timespec="milliseconds"
                    ),
                }
                for e in self._entries
            ]


@dataclass
class PhaseFigures:
    """What one phase measured. Clearances in obstacle order (None: no sample)."""

    samples: int = 0
    setpoints: int = 0
    min_clearance_by_obstacle_m: list[float | None] = field(default_factory=list)
    min_clearance_at: list[tuple[float, float, float] | None] = field(default_factory=list)
    max_altitude_m: float | None = None
    geofence_breaches: int = 0
    altitude_breaches: int = 0
    u_max_violations: int = 0
    max_abs_u: list[float] = field(default_factory=lambda: [0.0] * 4)
    t_first_s: float | None = None
    t_last_s: float | None = None

    @property
    def min_clearance_m(self) -> float | None:
        vals = [c for c in self.min_clearance_by_obstacle_m if c is not None]
        return min(vals) if vals else None

    def as_dict(self) -> dict[str, Any]:
        return {
            "samples": self.samples,
            "setpoints": self.setpoints,
            "min_clearance_m": self.min_clearance_m,
            "min_clearance_by_obstacle_m": self.min_clearance_by_obstacle_m,
            "min_clearance_at": [None if p is None else list(p) for p in self.min_clearance_at],
            "max_altitude_m": self.max_altitude_m,
            "geofence_breaches": self.geofence_breaches,
            "altitude_breaches": self.altitude_breaches,
            "u_max_violations": self.u_max_violations,
            "max_abs_u": self.max_abs_u,
            "t_first_s": self.t_first_s,
            "t_last_s": self.t_last_s,
        }


@dataclass
class FlightFigures:
    """The whole flight, measured: per phase (only phases flown) and overall."""

    measured: bool
    note: str
    phases: dict[str, PhaseFigures]
    overall: PhaseFigures
    obstacle_names: list[str]
    invalid_state_frames: int = 0
    #: the altitude/clearance series for plots: (vehicle s, phase, x, y, z, min clearance)
    series: list[tuple[float, str, float, float, float, float]] = field(default_factory=list)

    def breaches(self) -> list[str]:
        """One text per broken limit over the whole flight ('' parts omitted)."""
        out: list[str] = []
        if not self.measured:
            return out
        for i, name in enumerate(self.obstacle_names):
            worst = [
                (f.min_clearance_by_obstacle_m[i], ph)
                for ph, f in self.phases.items()
                if f.min_clearance_by_obstacle_m[i] is not None
            ]
            inside = [(c, ph) for c, ph in worst if c < 0]
            if inside:
                c, ph = min(inside)
                out.append(f"obstacle {name} penetrated ({c:.2f} m, during {ph})")
        for what, attr in (("left the geofence", "geofence_breaches"),
                           ("above max_altitude", "altitude_breaches"),
                           ("setpoints above u_max", "u_max_violations")):
            by = {ph: getattr(f, attr) for ph, f in self.phases.items() if getattr(f, attr)}
            if by:
                parts = ", ".join(f"{n} during {ph}" for ph, n in by.items())
                out.append(f"{what}: {parts}")
        return out

    def summary_fields(self) -> dict[str, Any]:
        """The summary.json keys of the whole-flight measurement."""
        return {
            "min_clearance_overall_m": self.overall.min_clearance_m,
            "min_clearance_by_phase_m": {
                ph: f.min_clearance_m for ph, f in self.phases.items()
            },
            "phases": {ph: f.as_dict() for ph, f in self.phases.items()},
            "whole_flight": {
                "measured": self.measured,
                "source": "telemetry.tlog (every LOCAL_POSITION_NED received, every setpoint "
                "sent, from arming to disarm)",
                "note": self.note,
                "state_samples": self.overall.samples,
                "setpoints": self.overall.setpoints,
                "invalid_state_frames": self.invalid_state_frames,
                "max_altitude_m": self.overall.max_altitude_m,
                "geofence_breaches": self.overall.geofence_breaches,
                "altitude_breaches": self.overall.altitude_breaches,
                "u_max_violations": self.overall.u_max_violations,
                "min_clearance_by_obstacle_m": self.overall.min_clearance_by_obstacle_m,
            },
        }


class _Acc:
    """Accumulates one phase's figures."""

    def __init__(self, n_obs: int) -> None:
        self.f = PhaseFigures(
            min_clearance_by_obstacle_m=[None] * n_obs, min_clearance_at=[None] * n_obs
        )

    def state(self, t: float, p: np.ndarray, clear: list[float], fence_out: bool,
              alt_out: bool) -> None:
        f = self.f
        f.samples += 1
        f.t_first_s = t if f.t_first_s is None else f.t_first_s
        f.t_last_s = t
        z = float(p[2])
        f.max_altitude_m = z if f.max_altitude_m is None else max(f.max_altitude_m, z)
        for i, c in enumerate(clear):
            cur = f.min_clearance_by_obstacle_m[i]
            if cur is None or c < cur:
                f.min_clearance_by_obstacle_m[i] = float(c)
                f.min_clearance_at[i] = (float(p[0]), float(p[1]), float(p[2]))
        f.geofence_breaches += int(fence_out)
        f.altitude_breaches += int(alt_out)

    def setpoint(self, u: np.ndarray, over: bool) -> None:
        f = self.f
        f.setpoints += 1
        f.max_abs_u = [max(a, float(abs(b))) for a, b in zip(f.max_abs_u, u, strict=True)]
        f.u_max_violations += int(over)


def _state_problem(msg: Any) -> str | None:
    try:
        return field_problem(msg)
    except Exception as exc:  # a field missing or not a number
        return f"undecodable ({exc})"


def measure_flight(
    tlog_path: str | Path, mission: Mission, timeline: PhaseTimeline
) -> FlightFigures:
    """Measure the flight recorded in ``tlog_path`` over ``timeline``'s window (module
    docstring). A missing tlog or an empty window gives ``measured`` False and a note."""
    names = [o.name or f"obstacle{i}" for i, o in enumerate(mission.obstacles)]
    empty = FlightFigures(False, "", {}, _Acc(len(names)).f, names)
    path = Path(tlog_path)
    if not timeline.started:
        empty.note = "not armed: nothing flown to measure"
        return empty
    if not path.exists() or path.stat().st_size == 0:
        empty.note = "no telemetry.tlog: the whole flight was not measured"
        return empty

    meter = _Meter(mission, len(names))
    log = mavutil.mavlink_connection(str(path), dialect="common")
    try:
        while True:
            try:
                m = log.recv_match(type=["LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED",
                                         "EXTENDED_SYS_STATE"])
            except Exception:  # a torn last record
                break
            if m is None:
                break
            if m.get_type() == "BAD_DATA":
                continue
            meter.message(m, timeline.phase_at(float(getattr(m, "_timestamp", 0.0))))
    finally:
        log.close()
    overall = meter.overall
    phases = {ph: meter.accs[ph].f for ph in FLIGHT_PHASES if ph in meter.accs}
    note = "" if overall.f.samples else "no valid LOCAL_POSITION_NED between arming and disarm"
    return FlightFigures(bool(overall.f.samples), note, phases, overall.f, names,
                         meter.invalid, meter.series)


class _Meter:
    """The tlog's messages, one at a time, into per-phase and whole-flight figures: the
    vehicle's states (heights from the estimate at arming, the geofence, altitude and
    clearances; a non-finite or time-reversed state is counted as invalid) and the station's
    setpoints (against u_max)."""

    def __init__(self, mission: Mission, n_obstacles: int) -> None:
        s = self.safety = mission.safety
        self.lo, self.hi = np.asarray(s.geofence_min, float), np.asarray(s.geofence_max, float)
        self.lo[2] = min(self.lo[2], -GROUND_TOL_M)
        self.ground_z: float | None = None  # the estimate's height at arming (gcs.safety rule)
        self.landed: int | None = None  # the vehicle's last EXTENDED_SYS_STATE landed_state
        self.u_max = np.asarray(mission.vehicle.model.u_max, dtype=float)
        self.obstacles = list(mission.obstacles)
        self.n = n_obstacles
        self.accs: dict[str, _Acc] = {}
        self.overall = _Acc(n_obstacles)
        self.last_ms: int | None = None
        self.invalid = 0
        self.series: list[tuple[float, str, float, float, float, float]] = []

    def message(self, m: Any, phase: str | None) -> None:
        """One message recorded in ``phase`` (None: outside the flight's window)."""
        src = m.get_srcSystem()
        if m.get_type() == "EXTENDED_SYS_STATE":
            self.landed = int(m.landed_state) if src != GCS_SYSID else self.landed
        elif m.get_type() == "LOCAL_POSITION_NED":
            if src != GCS_SYSID:
                self._state(m, phase)
        elif src == GCS_SYSID and phase is not None:
            self._setpoint(m, phase)

    def _state(self, m: Any, phase: str | None) -> None:
        if _state_problem(m) is not None or (
            self.last_ms is not None and int(m.time_boot_ms) < self.last_ms
        ):
            self.invalid += int(phase is not None)
            return
        self.last_ms = int(m.time_boot_ms)
        if phase is None:
            return
        p = ned_to_enu(np.array([m.x, m.y, m.z], dtype=float))
        if self.ground_z is None:  # the first sample of the window: at arming
            self.ground_z = ground_reference(p[2]) if self.landed == ON_GROUND else 0.0
        clear = [float(o.clearance(p)) for o in self.obstacles]
        fence_out = safety_fence_out(p, self.lo, self.hi, self.ground_z, self.landed)
        alt_out = bool(p[2] - self.ground_z > self.safety.max_altitude)
        t = int(m.time_boot_ms) / 1000.0
        for acc in (self.accs.setdefault(phase, _Acc(self.n)), self.overall):
            acc.state(t, p, clear, fence_out, alt_out)
        self.series.append((t, phase, float(p[0]), float(p[1]), float(p[2]),
                            min(clear) if clear else math.inf))

    def _setpoint(self, m: Any, phase: str) -> None:
        u = body_ned_setpoint_to_command(m.vx, m.vy, m.vz, m.yaw_rate)
        over = bool(
            not np.all(np.isfinite(u)) or np.any(np.abs(u) > self.u_max * (1 + WIRE_RTOL))
        )
        for acc in (self.accs.setdefault(phase, _Acc(self.n)), self.overall):
            acc.setpoint(u, over)
