"""The TUI's view model: one immutable :class:`FlightView` per session snapshot
(:func:`view_from_snapshot`), the event-log line :class:`UiEvent`, the plot history, the
operator's next-step hint, and the formatting helpers the panels share.

Frames and units: positions ENU metres from home (x east, y north, z up), velocities ENU m/s,
yaw degrees CCW from east, inputs u = [u_x fwd, u_y left, u_z up (m/s), u_psi (rad/s)], times
in vehicle seconds. No Textual import here, so this module is cheap to test.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controller import frames
from gcs.engine.types import LinkStatus

#: Axis labels and units of the four NMPC inputs.
INPUT_AXES: tuple[tuple[str, str], ...] = (
    ("u_x", "m/s"),
    ("u_y", "m/s"),
    ("u_z", "m/s"),
    ("u_psi", "rad/s"),
)


#: Runner phases in which the session streams setpoints (quitting there must switch to Hold).
STREAMING_PHASES = ("takeoff", "prestream", "tracking")


@dataclass(frozen=True)
class FlightView:
    """Everything the panels display at one instant (None: not known yet)."""

    # link and vehicle
    link: str = "disconnected"  # disconnected | connecting | connected | lost
    url: str = ""
    heartbeat_age_s: float | None = None
    autopilot: str = "-"
    #: the autopilot's modes: external control (setpoints), Hold, land ("-": not known)
    modes: str = "-"
    mode: str = "-"
    armed: bool = False
    landed: str = "-"
    battery_v: float | None = None
    battery_pct: float | None = None
    position: np.ndarray | None = None  # (3,) ENU m
    velocity: np.ndarray | None = None  # (3,) ENU m/s
    yaw_deg: float | None = None  # CCW from east
    vehicle_time_s: float | None = None
    # mission
    phase: str = "idle"
    progress: float = 0.0  # 0..1 of the planned tracking time
    elapsed_s: float | None = None
    remaining_s: float | None = None
    reference_position: np.ndarray | None = None  # (3,) ENU m, the reference now
    # controller
    u: np.ndarray | None = None  # (4,) last input sent
    streaming: bool = False  # setpoints are flowing now (else u is the last one sent)
    u_max: np.ndarray | None = None  # (4,)
    predicted: np.ndarray | None = None  # (N+1, 8) predicted states of the last solve
    steps: int = 0
    solve_ms_median: float | None = None
    solve_ms_p99: float | None = None
    iterations: int | None = None
    fallbacks: int = 0
    lyapunov_v: float | None = None
    margin: float | None = None  # stability-constraint margin of the last step
    wind_estimate: np.ndarray | None = None  # (3,) ENU m/s, the NMPC's disturbance estimate
    missed_periods: int = 0
    safety_counts: dict[str, int] = field(default_factory=dict)

    @property
    def flying(self) -> bool:
        """Armed and not known to be on the ground: quitting needs a decision."""
        return self.armed and self.landed != "ON_GROUND"


@dataclass(frozen=True)
class UiEvent:
    """One event-log line: vehicle time (s, None if unknown), severity info|warning|critical,
    source (statustext, safety, mode, operator, link, ...) and text."""

    t: float | None
    severity: str
    source: str
    text: str


def view_from_snapshot(snap: Any, mission: Any, url: str) -> FlightView:
    """Runner :class:`gcs.engine.SessionSnapshot` -> :class:`FlightView` (ENU, deg, s)."""
    pos = None if snap.position_enu is None else np.asarray(snap.position_enu, float)
    vel_world = None
    if snap.velocity_body is not None and snap.yaw_rad is not None:
        vel_world = frames.body_to_world_enu(np.asarray(snap.velocity_body, float), snap.yaw_rad)
    step = snap.last_step
    predicted = None if step is None else np.asarray(step.predicted_states, float)
    iterations = None if step is None else int(step.iterations)
    ref_pos = None
    if snap.phase in ("tracking", "paused"):
        ref_pos = np.asarray(mission.reference.sample(snap.elapsed_s).eta[:3], float)
    return FlightView(
        link=snap.link_status,
        url=url,
        heartbeat_age_s=snap.heartbeat_age_s,
        autopilot=snap.autopilot,
        modes=(
            f"{snap.external_mode}, hold {snap.hold_mode}, land {snap.land_mode}"
            if snap.external_mode and snap.link_status != LinkStatus.DISCONNECTED
            else "-"
        ),
        mode=snap.mode,
        armed=snap.armed,
        landed=snap.landed_state,
        battery_v=snap.battery_voltage_v,
        battery_pct=snap.battery_remaining_pct,
        position=pos,
        velocity=vel_world,
        yaw_deg=None if snap.yaw_rad is None else math.degrees(snap.yaw_rad),
        vehicle_time_s=snap.vehicle_time_s,
        phase=snap.phase,
        progress=snap.progress,
        elapsed_s=snap.elapsed_s,
        remaining_s=snap.remaining_s,
        reference_position=ref_pos,
        u=None if snap.last_u_sent is None else np.asarray(snap.last_u_sent, float),
        streaming=snap.phase in STREAMING_PHASES and snap.mode == snap.external_mode,
        u_max=np.asarray(mission.vehicle.model.u_max, float),
        predicted=predicted,
        steps=snap.steps,
        solve_ms_median=snap.solve_ms_median,
        solve_ms_p99=snap.solve_ms_p99,
        iterations=iterations,
        fallbacks=snap.fallbacks,
        lyapunov_v=snap.V,
        margin=snap.margin,
        wind_estimate=(None if getattr(snap, "wind_estimate", None) is None
                       else np.asarray(snap.wind_estimate, float)),
        missed_periods=snap.missed_periods,
        safety_counts=dict(snap.safety_counts),
    )


def next_step_hint(
    view: FlightView,
    *,
    mission_loaded: bool,
    connected: bool,
    preflight_ok: bool | None,
    busy: str | None,
) -> str:
    """What the operator can do now, in keys (the Mission panel's *next* line): from the view,
    whether a mission is loaded, a session exists (``connected``), the preflight verdict (None:
    not run) and the running exclusive operator command (``busy``, None: none)."""
    if busy and busy != "mission":
        return f"wait: {busy} ..."
    if not mission_loaded:
        return "m pick a mission"
    if not connected or view.link == "disconnected":
        return "c connect (runs preflight)"
    if view.link == "lost":
        return "link lost: the vehicle's failsafe is in charge"
    if preflight_ok is None:
        return "wait: preflight ..."
    if not preflight_ok:
        return "preflight failed: fix it, m mission / q quit"
    return _flight_hint(view)


def _flight_hint(view: FlightView) -> str:
    """:func:`next_step_hint` once connected with a passed preflight: by phase."""
    phase = view.phase
    if phase in ("tracking", "prestream"):
        return "p pause · l land · x abort"
    if phase == "paused":
        return "p resume · l land · x abort"
    if phase == "takeoff":
        return "wait: climbing · p hold · x abort"
    if phase in ("ready", "hold"):
        return "s start mission · l land · x abort"
    if phase == "landing":
        return "wait: landing · x abort"
    if not view.armed:
        return "t take off · a arm · q quit"  # (t arms first: see help)
    return "t take off · l land"


class FlightHistory:
    """Flown path and altitude trace for the plots, appended on each new vehicle time.

    Holds at most ``max_points`` samples (the oldest are dropped), so redraw cost stays bounded.
    """

    def __init__(self, max_points: int = 3000) -> None:
        self.t: deque[float] = deque(maxlen=max_points)
        self.pos: deque[tuple[float, float, float]] = deque(maxlen=max_points)
        self.ref_z: deque[float | None] = deque(maxlen=max_points)
        self._last_t: float | None = None

    def add(self, view: FlightView) -> bool:
        """Append the view's position if its vehicle time is new; True if appended."""
        if view.position is None or view.vehicle_time_s is None:
            return False
        if self._last_t is not None and view.vehicle_time_s <= self._last_t:
            return False
        self._last_t = view.vehicle_time_s
        self.t.append(float(view.vehicle_time_s))
        p = view.position
        self.pos.append((float(p[0]), float(p[1]), float(p[2])))
        r = view.reference_position
        self.ref_z.append(None if r is None else float(r[2]))
        return True

    def clear(self) -> None:
        self.t.clear()
        self.pos.clear()
        self.ref_z.clear()
        self._last_t = None

    def __len__(self) -> int:
        return len(self.t)


def thin(values: list, max_points: int) -> list:
    """Every k-th element (always keeping the last) so that at most ~``max_points`` remain:
    bounds the plotting cost of long histories."""
    n = len(values)
    if n <= max_points:
        return list(values)
    k = -(-n // max_points)
    out = list(values)[::k]
    if (n - 1) % k:
        out.append(values[-1])
    return out


def reference_path(reference, duration_s: float, n: int = 400) -> np.ndarray:
    """(n, 3) ENU positions of ``reference`` sampled uniformly over [0, duration_s]."""
    ts = np.linspace(0.0, max(float(duration_s), 1e-3), n)
    return np.array([reference.sample(float(t)).eta[:3] for t in ts])


def circle_xy(center: np.ndarray, radius: float, n: int = 64) -> tuple[list[float], list[float]]:
    """Points of a circle in the x-y plane (ENU m), closed."""
    a = np.linspace(0.0, 2.0 * np.pi, n)
    return (
        (center[0] + radius * np.cos(a)).tolist(),
        (center[1] + radius * np.sin(a)).tolist(),
    )


def equal_aspect_limits(
    xs: np.ndarray, ys: np.ndarray, width_cells: int, height_cells: int, pad: float = 0.5
) -> tuple[tuple[float, float], tuple[float, float]]:
    """x/y limits (m) that show every point with equal metres per unit length on screen.

    A terminal cell is about twice as tall as it is wide, so one row spans two columns' worth of
    metres. ``width_cells``/``height_cells`` are the plot canvas size in cells.
    """
    x0, x1 = float(np.min(xs)) - pad, float(np.max(xs)) + pad
    y0, y1 = float(np.min(ys)) - pad, float(np.max(ys)) + pad
    w = max(width_cells, 1)
    h = max(height_cells, 1) * 2.0  # in column-widths
    span_x, span_y = x1 - x0, y1 - y0
    scale = max(span_x / w, span_y / h)  # metres per column width
    cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    half_x, half_y = scale * w / 2.0, scale * h / 2.0
    return (cx - half_x, cx + half_x), (cy - half_y, cy + half_y)


def fmt(value: float | None, spec: str = ".2f", unit: str = "") -> str:
    """Format a number, or a dash if unknown."""
    if value is None or not np.isfinite(value):
        return "-"
    return f"{value:{spec}}{(' ' + unit) if unit else ''}"


def fmt_vec(v: np.ndarray | None, spec: str = "+.2f") -> str:
    """Format a 3-vector as '+1.00 -2.00 +0.50', or a dash."""
    if v is None:
        return "-"
    return " ".join(f"{float(c):{spec}}" for c in v[:3])
