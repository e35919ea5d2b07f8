"""Mission files (TOML): schema, validation and conversion to controller objects.

Frames and units: positions are local ENU metres from home (x east, y north, z up), yaw in
degrees in the file (CCW from east) and radians inside. Converted to MAVLink NED/FRD only by
``controller.frames`` at the link boundary. Schema: ``missions/README.md``.

Every error is a :class:`MissionError` whose text is one line: ``FILE: key.path: what is wrong``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from controller.fences import Fence
from controller.geodetic import GeoPoint
from controller.lyapunov import LbscGains
from controller.model import QuadModel
from controller.obstacles import Obstacle
from controller.reference import Reference
from gcs.mission_geo import (
    FenceSection,
    GeoError,
    OriginSection,
    OriginSource,
    RallySection,
    localize,
)
from gcs.validation import first_error

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vec4 = Annotated[list[float], Field(min_length=4, max_length=4)]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class MissionError(ValueError):
    """A mission file is unreadable or invalid; ``str()`` is one line naming file and key."""

    def __init__(self, path: str | Path, key: str, message: str) -> None:
        self.path = str(path)
        self.key = key
        self.message = message
        super().__init__(f"{self.path}: {key}: {message}" if key else f"{self.path}: {message}")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _finite(values: list[float] | float, name: str) -> None:
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite numbers")


class VehicleSection(_Strict):
    """[vehicle]: the model the NMPC uses (and the mock flies): S, F (1/s) or tau (s) + gain."""

    tau: Vec4 | None = None
    gain: Vec4 | None = None
    S: list[float] | list[list[float]] | None = None
    F: list[float] | list[list[float]] | None = None
    u_max: float | Vec4 = 1.0
    takeoff_altitude: PosFloat = 1.5
    takeoff_speed: PosFloat = 1.0
    land_speed: PosFloat = 0.7
    #: transport delay of the velocity loop (s), as `gcs identify --delay` fits it
    delay: Annotated[float, Field(ge=0.0, le=2.0, allow_inf_nan=False)] = 0.0

    @field_validator("u_max")
    @classmethod
    def _u_max_positive(cls, v: float | list[float]) -> float | list[float]:
        arr = np.atleast_1d(np.asarray(v, dtype=float))
        if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            raise ValueError(f"must be > 0 on every axis (m/s, m/s, m/s, rad/s), got {v}")
        return v

    @field_validator("tau")
    @classmethod
    def _tau_positive(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and (not all(math.isfinite(t) and t > 0 for t in v)):
            raise ValueError(f"time constants must be > 0 s, got {v}")
        return v

    @model_validator(mode="after")
    def _one_model_form(self) -> VehicleSection:
        if (self.S is None) != (self.F is None):
            raise ValueError("give both S and F, or neither (then tau/gain are used)")
        if self.S is not None and (self.tau is not None or self.gain is not None):
            raise ValueError("give either S and F, or tau (and gain), not both")
        return self

    def to_model(self) -> QuadModel:
        if self.S is not None:
            return QuadModel(
                S=np.asarray(self.S, float), F=np.asarray(self.F, float), u_max=self.u_max
            )
        return QuadModel.from_time_constants(
            tau=self.tau or (0.5, 0.5, 1.0 / 3.0, 0.2),
            gain=self.gain or (1, 1, 1, 1),
            u_max=self.u_max,
        )


class YawSection(_Strict):
    """[trajectory.yaw]: heading reference mode."""

    mode: Literal["fixed", "tangent", "look_at"] = "tangent"
    yaw_deg: float = 0.0  # fixed heading, degrees CCW from east
    point: Vec3 | None = None  # look_at target, ENU m

    @model_validator(mode="after")
    def _point_for_look_at(self) -> YawSection:
        if self.mode == "look_at" and self.point is None:
            raise ValueError("mode 'look_at' needs point = [x, y, z] (ENU m)")
        return self


class TrajectorySection(_Strict):
    """[trajectory]: one of the controller's reference types; see missions/README.md."""

    type: Literal["hover", "line", "circle", "figure_eight", "helix", "waypoints", "route"]
    position: Vec3 | None = None  # hover
    start: Vec3 | None = None  # line
    end: Vec3 | None = None  # line
    center: Vec3 | None = None  # circle, figure_eight, helix
    radius: PosFloat | None = None
    period: PosFloat | None = None  # s per lap
    phase_deg: float = 0.0
    clockwise: bool = False
    climb_rate: float | None = None  # helix, m/s
    points: list[Vec3] | None = None  # waypoints
    duration: PosFloat | None = None  # line, s
    max_speed: PosFloat | None = None  # line, waypoints, m/s
    max_accel: PosFloat | None = None  # waypoints, m/s^2
    # route (controller.legs): per-leg peak speed (m/s; default max_speed), per-point hold (s)
    # and acceptance radius (m, kept for export: the reference stops on every point)
    speeds: list[PosFloat] | None = None
    holds: list[NonNegFloat] | None = None
    acceptance_radius: list[NonNegFloat] | None = None  # 0: the autopilot default
    yaw: YawSection = YawSection()

    @model_validator(mode="after")
    def _required_per_type(self) -> TrajectorySection:
        need = {
            "hover": ["position"],
            "line": ["start", "end"],
            "circle": ["center", "radius", "period"],
            "figure_eight": ["center", "radius", "period"],
            "helix": ["center", "radius", "period", "climb_rate"],
            "waypoints": ["points", "max_speed"],
            "route": ["points", "max_speed"],
        }[self.type]
        missing = [k for k in need if getattr(self, k) is None]
        if missing:
            raise ValueError(f"type '{self.type}' needs {', '.join(missing)}")
        if self.type == "line" and (self.duration is None) == (self.max_speed is None):
            raise ValueError("type 'line' needs exactly one of duration (s) or max_speed (m/s)")
        if self.type in ("waypoints", "route") and len(self.points or []) < 2:
            raise ValueError(f"type '{self.type}' needs at least 2 points")
        if self.type == "route":
            _route_lengths(self)
        elif any(v is not None for v in (self.speeds, self.holds, self.acceptance_radius)):
            raise ValueError("speeds, holds and acceptance_radius belong to type 'route'")
        return self

    def to_reference(self) -> Reference:
        from controller import trajectories as tr

        y = self.yaw
        if y.mode == "fixed":
            yaw = tr.YawFixed(math.radians(y.yaw_deg))
        elif y.mode == "tangent":
            yaw = tr.YawTangent()
        else:
            yaw = tr.YawLookAt(y.point)
        phase = math.radians(self.phase_deg)
        if self.type == "hover":
            path = tr.Hover(self.position)
        elif self.type == "line":
            path = tr.Line(self.start, self.end, duration=self.duration, max_speed=self.max_speed)
        elif self.type == "circle":
            path = tr.Circle(
                self.center, self.radius, self.period, phase=phase, clockwise=self.clockwise
            )
        elif self.type == "figure_eight":
            path = tr.FigureEight(self.center, self.radius, self.period, phase=phase)
        elif self.type == "helix":
            path = tr.Helix(
                self.center, self.radius, self.period, climb_rate=self.climb_rate, phase=phase
            )
        elif self.type == "route":
            from controller.legs import Legs

            n = len(self.points or [])
            path = Legs(self.points, self.speeds or [self.max_speed] * (n - 1), self.holds)
        else:
            path = tr.Waypoints(self.points, max_speed=self.max_speed, max_accel=self.max_accel)
        return tr.Trajectory(path, yaw)


def _route_lengths(t: TrajectorySection) -> None:
    """A route's per-leg and per-point lists must match its points."""
    n = len(t.points or [])
    for key, want in (("speeds", n - 1), ("holds", n), ("acceptance_radius", n)):
        got = getattr(t, key)
        if got is not None and len(got) != want:
            raise ValueError(f"{key} needs {want} entries for {n} points, got {len(got)}")


class ObstacleSection(_Strict):
    """[[obstacles]]: centre ENU m, physical radius m, safety radius r_s m (>= radius)."""

    name: str = ""
    shape: Literal["sphere", "cylinder"] = "sphere"
    center: Vec3
    radius: PosFloat
    safety_radius: PosFloat

    @model_validator(mode="after")
    def _rs_covers_radius(self) -> ObstacleSection:
        _finite(self.center, "center")
        if self.safety_radius < self.radius:
            raise ValueError(
                f"safety_radius ({self.safety_radius} m) must be >= radius ({self.radius} m)"
            )
        return self


def _diag_pd(v: float | list[float], n: int, name: str, allow_zero: bool) -> tuple[float, ...]:
    """A diagonal weight from a scalar or n entries; PD (or PSD with ``allow_zero``)."""
    arr = np.asarray(v, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name} must be a scalar or {n} diagonal entries, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0) or (not allow_zero and np.any(arr <= 0)):
        kind = "positive semi-definite (entries >= 0)" if allow_zero else "positive definite (> 0)"
        raise ValueError(f"{name} must be {kind}, got {arr.tolist()}")
    return tuple(float(x) for x in arr)


class ControllerSection(_Strict):
    """[controller]: NMPC parameters (paper notation)."""

    horizon: Annotated[int, Field(ge=1, le=400)] = 20
    delta: PosFloat = 0.05  # s
    Q: float | list[float] = [10.0, 10.0, 10.0, 1.0, 1.0, 1.0, 1.0, 1.0]  # diagonal
    R: float | list[float] = 0.1  # diagonal
    Q_terminal: float | list[float] | None = None  # diagonal
    alpha1: PosFloat = 1.0
    alpha2: PosFloat = 1.0
    obstacle_lambda: NonNegFloat = 50.0
    obstacle_k: PosFloat = 5.0
    solver: Literal["fast", "ipopt"] = "fast"
    stability_constraint: bool = True
    # (1d) handling (controller.nmpc): "enforce" + "fallback" is the paper as written
    constraint_near_obstacles: Literal["release", "enforce"] = "release"
    infeasible_constraint: Literal["relax", "fallback"] = "relax"
    obstacle_cost: bool = True
    # m added to every obstacle's r_s in the NMPC (the model's position error over one
    # horizon, as `gcs identify --write` measures it on the identification flight)
    obstacle_margin: Annotated[float, Field(ge=0.0, le=2.0, allow_inf_nan=False)] = 0.0
    deadline_ms: PosFloat | None = None
    rk4_substeps: Annotated[int, Field(ge=1, le=20)] | None = None
    # station-side estimation in the tracking loop (gcs.engine.tracking), not NmpcConfig keys
    disturbance_estimate: bool = True  # wind observer -> NmpcController.step(wind_enu=)
    disturbance_time_constant: Annotated[float, Field(gt=0, le=60, allow_inf_nan=False)] = 1.5
    delay_compensation: bool | None = None  # None: on when [vehicle] delay > 0

    @field_validator("Q")
    @classmethod
    def _q_psd(cls, v):
        _diag_pd(v, 8, "Q", allow_zero=True)
        return v

    @field_validator("R")
    @classmethod
    def _r_pd(cls, v):
        _diag_pd(v, 4, "R", allow_zero=False)
        return v

    @field_validator("Q_terminal")
    @classmethod
    def _qt_psd(cls, v):
        if v is not None:
            _diag_pd(v, 8, "Q_terminal", allow_zero=True)
        return v

    @model_validator(mode="after")
    def _delta_within_one_second(self) -> ControllerSection:
        if self.deadline_ms is not None and self.deadline_ms > 1000.0 * self.delta:
            raise ValueError(
                f"deadline_ms ({self.deadline_ms}) must not exceed the control period delta "
                f"({1000.0 * self.delta:g} ms)"
            )
        return self

    def to_config(self):
        from controller.nmpc import NmpcConfig

        q = _diag_pd(self.Q, 8, "Q", True)
        kwargs: dict[str, Any] = dict(
            N=self.horizon,
            delta=self.delta,
            Q=q,
            R=_diag_pd(self.R, 4, "R", False),
            Q_terminal=q
            if self.Q_terminal is None
            else _diag_pd(self.Q_terminal, 8, "Q_terminal", True),
            gains=LbscGains(self.alpha1, self.alpha2),
            obstacle_lambda=self.obstacle_lambda,
            obstacle_k=self.obstacle_k,
            stability_constraint=self.stability_constraint,
            constraint_near_obstacles=self.constraint_near_obstacles,
            infeasible_constraint=self.infeasible_constraint,
            obstacle_cost=self.obstacle_cost,
            obstacle_margin=self.obstacle_margin,
            solver=self.solver,
            deadline_s=None if self.deadline_ms is None else self.deadline_ms / 1000.0,
        )
        if self.rk4_substeps is not None:
            kwargs["rk4_substeps"] = self.rk4_substeps
        return NmpcConfig(**kwargs)


class SafetySection(_Strict):
    """[safety]: limits enforced by the GCS safety monitor (ENU m, s)."""

    geofence_min: Vec3 = [-20.0, -20.0, -0.5]
    geofence_max: Vec3 = [20.0, 20.0, 10.0]
    max_altitude: PosFloat = 10.0
    max_tracking_error: PosFloat = 3.0
    telemetry_timeout_s: PosFloat = 0.5
    abort_action: Literal["hold", "land"] = "land"
    # m kept from every [[fences]] boundary beyond the stopping distance (gcs.safety)
    fence_margin: NonNegFloat = 0.5

    @model_validator(mode="after")
    def _box(self) -> SafetySection:
        if any(lo >= hi for lo, hi in zip(self.geofence_min, self.geofence_max, strict=True)):
            raise ValueError("geofence_min must be < geofence_max on every axis")
        return self


#: Default ``[plan] clearance_margin`` (m): the whole-flight plan (``gcs.plan``) keeps every
#: segment at least this far from every obstacle's physical surface.
DEFAULT_CLEARANCE_MARGIN_M = 0.3


#: Default ``[plan] start_ramp_s`` (s): the reference's clock rate rises from 0 to 1 over
#: this much vehicle time at the start (``gcs.engine.progress``).
DEFAULT_START_RAMP_S = 2.0


class PlanSection(_Strict):
    """[plan]: take off, track for ``duration`` s or ``laps`` laps, hold ``hold_s`` s, land
    (at ``land_at`` = [x, y] ENU m if given, else below the hold point); every planned segment
    keeps ``clearance_margin`` m from every obstacle's physical surface. Reference timing
    (:class:`TimingSpec`, ``gcs.engine.progress``): ``start_ramp_s``, ``governor`` and its
    ``governor_*`` keys (error thresholds as fractions of ``safety.max_tracking_error``)."""

    duration: PosFloat | None = None
    laps: PosFloat | None = None
    hold_s: NonNegFloat = 1.0
    land: bool = True
    land_at: Vec2 | None = None
    clearance_margin: NonNegFloat = DEFAULT_CLEARANCE_MARGIN_M
    start_ramp_s: NonNegFloat = DEFAULT_START_RAMP_S
    governor: bool = True
    governor_error_start: Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)] = 0.1
    governor_error_full: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.5
    governor_min_rate: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.2
    governor_slew: PosFloat = 1.0
    governor_measure: Literal["lag", "error"] = "lag"

    @field_validator("land_at")
    @classmethod
    def _land_at_finite(cls, v: list[float] | None) -> list[float] | None:
        if v is not None:
            _finite(v, "land_at")
        return v

    @model_validator(mode="after")
    def _one_length(self) -> PlanSection:
        if self.duration is not None and self.laps is not None:
            raise ValueError("give duration (s) or laps, not both")
        if self.governor_error_full <= self.governor_error_start:
            raise ValueError(
                "governor_error_full must be > governor_error_start (fractions of "
                "safety.max_tracking_error)"
            )
        return self


class MissionFile(_Strict):
    """The whole TOML document."""

    name: Annotated[str, Field(min_length=1, max_length=80, pattern=r"^[A-Za-z0-9_.-]+$")]
    description: str = ""
    vehicle: VehicleSection = VehicleSection()
    trajectory: TrajectorySection
    obstacles: list[ObstacleSection] = []
    controller: ControllerSection = ControllerSection()
    safety: SafetySection = SafetySection()
    plan: PlanSection = PlanSection()
    origin: OriginSection | None = None
    fences: list[FenceSection] = []
    rally: list[RallySection] = []


@dataclass(frozen=True)
class VehicleSpec:
    """The vehicle as the mission describes it."""

    model: QuadModel
    takeoff_altitude: float  # m above home
    takeoff_speed: float  # m/s
    land_speed: float  # m/s
    delay: float = 0.0  # s, velocity-loop transport delay ([vehicle] delay)


@dataclass(frozen=True)
class EstimationSpec:
    """What the tracking loop does around the NMPC ([controller] keys): the wind observer
    (``controller.disturbance``, time constant ``disturbance_time_constant_s`` s) and the
    prediction of the measured state over ``delay_s`` (``controller.delay``; 0 = off)."""

    disturbance_estimate: bool = True
    disturbance_time_constant_s: float = 1.5
    delay_s: float = 0.0  # s the measured state is predicted forward (0: no compensation)


@dataclass(frozen=True)
class SafetyLimits:
    """GCS safety limits: geofence box (ENU m), altitude (m), tracking error (m), staleness (s)."""

    geofence_min: np.ndarray
    geofence_max: np.ndarray
    max_altitude: float
    max_tracking_error: float
    telemetry_timeout_s: float
    abort_action: str
    #: [[fences]] (controller.fences, ENU m); the monitor holds before one is crossed
    fences: tuple[Fence, ...] = ()
    #: m kept from a fence beyond the stopping distance
    fence_margin_m: float = 0.5
    #: s: the stopping distance is the horizontal speed times this (gcs.safety)
    stop_time_s: float = 0.0


@dataclass(frozen=True)
class TimingSpec:
    """How the mission's reference clock s advances (``gcs.engine.progress``), [plan] keys:
    its rate rises C1-smoothly from 0 to 1 over ``start_ramp_s`` s of vehicle time (0: starts
    at 1); with ``governor`` the rate drops, linearly in the tracking error e, from 1 at
    ``error_start_m`` to ``min_rate`` at ``error_full_m`` and beyond (metres: the fractions
    of the file times ``safety.max_tracking_error``), and to what the model can fly against
    the estimated wind; it changes by at most ``slew_per_s`` per second."""

    start_ramp_s: float = DEFAULT_START_RAMP_S
    governor: bool = True
    error_start_m: float = 0.3
    error_full_m: float = 1.5
    min_rate: float = 0.2
    slew_per_s: float = 1.0
    measure: str = "lag"  # "lag" (along-path) or "error" (distance), gcs.engine.progress


@dataclass(frozen=True)
class FlightPlan:
    """Tracking length (s of reference time), hold time after tracking (s), land at the end,
    where to land (``land_at`` [x, y] ENU m) and the planning clearance margin (m)."""

    track_duration_s: float
    hold_s: float
    land: bool
    land_at: tuple[float, float] | None = None  # ENU m; None = below the hold point
    clearance_margin: float = DEFAULT_CLEARANCE_MARGIN_M  # m, see gcs.plan
    timing: TimingSpec = TimingSpec()


@dataclass(frozen=True)
class Mission:
    """A validated mission, ready to fly."""

    name: str
    description: str
    path: Path
    text: str
    vehicle: VehicleSpec
    reference: Reference
    trajectory_type: str
    obstacles: list[Obstacle]
    controller: Any  # controller.nmpc.NmpcConfig
    safety: SafetyLimits
    plan: FlightPlan
    estimation: EstimationSpec = EstimationSpec()
    #: the geographic origin of the local frame (None: a local-ENU mission)
    origin: GeoPoint | None = None
    #: where it came from ("explicit", "home_position", "gps_global_origin"; None without one)
    origin_source: OriginSource | None = None
    #: rally points (ENU m), kept for export and shown by gcs check
    rally: tuple[tuple[float, float, float], ...] = ()


def _first_error(path: Path, exc: ValidationError) -> MissionError:
    key, msg, more = first_error(exc, "the mission schema; see missions/README.md")
    return MissionError(path, key, msg + (f" (+{more} more)" if more else ""))


def parse_mission(
    text: str, path: str | Path = "<mission>", origin: GeoPoint | None = None
) -> Mission:
    """Validate TOML text and build the controller objects; raises MissionError.
    ``origin``: the vehicle's origin (``gcs.geo_origin``) for a mission whose ``[origin]``
    names a vehicle source; an explicit ``[origin]`` in the file wins."""
    path = Path(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(path, "", f"invalid TOML: {exc}") from None
    try:
        data, origin, source = localize(data, origin)
    except GeoError as exc:
        raise MissionError(path, exc.key, exc.message) from None
    except ValidationError as exc:
        err = _first_error(path, exc)
        raise MissionError(path, "origin" + ("." + err.key if err.key else ""),
                           err.message) from None
    try:
        doc = MissionFile.model_validate(data)
    except ValidationError as exc:
        raise _first_error(path, exc) from None
    try:
        model = doc.vehicle.to_model()
    except ValueError as exc:
        raise MissionError(path, "vehicle", str(exc)) from None
    try:
        reference = doc.trajectory.to_reference()
    except ValueError as exc:
        raise MissionError(path, "trajectory", str(exc)) from None
    try:
        config = doc.controller.to_config()
    except ValueError as exc:
        raise MissionError(path, "controller", str(exc)) from None
    obstacles = [
        Obstacle(tuple(o.center), o.radius, o.safety_radius, o.shape, o.name or f"obstacle{i}")
        for i, o in enumerate(doc.obstacles)
    ]
    if doc.plan.duration is not None:
        track = doc.plan.duration
    elif doc.plan.laps is not None:
        if not reference.duration:
            raise MissionError(
                path,
                "plan.laps",
                f"trajectory '{doc.trajectory.type}' has no lap length; use plan.duration",
            )
        track = doc.plan.laps * reference.duration
    elif reference.duration:
        track = reference.duration
    else:
        raise MissionError(
            path, "plan.duration", f"needed for trajectory '{doc.trajectory.type}' (s)"
        )
    if track < doc.controller.delta:
        raise MissionError(path, "plan.duration", f"tracking time {track} s is shorter than delta")
    s = doc.safety
    land_at = None if doc.plan.land_at is None else (doc.plan.land_at[0], doc.plan.land_at[1])
    if land_at is not None and not all(
        lo < v < hi
        for v, lo, hi in zip(land_at, s.geofence_min[:2], s.geofence_max[:2], strict=True)
    ):
        raise MissionError(
            path,
            "plan.land_at",
            f"{list(land_at)} is outside the geofence (x in [{s.geofence_min[0]:g}, "
            f"{s.geofence_max[0]:g}], y in [{s.geofence_min[1]:g}, {s.geofence_max[1]:g}] m)",
        )
    return Mission(
        name=doc.name,
        description=doc.description,
        path=path,
        text=text,
        vehicle=VehicleSpec(
            model, doc.vehicle.takeoff_altitude, doc.vehicle.takeoff_speed,
            doc.vehicle.land_speed, doc.vehicle.delay,
        ),
        reference=reference,
        trajectory_type=doc.trajectory.type,
        obstacles=obstacles,
        controller=config,
        safety=SafetyLimits(
            np.array(s.geofence_min),
            np.array(s.geofence_max),
            s.max_altitude,
            s.max_tracking_error,
            s.telemetry_timeout_s,
            s.abort_action,
            tuple(f.to_fence(i) for i, f in enumerate(doc.fences)),
            float(s.fence_margin),
            _stop_time(model, config.delta),
        ),
        plan=FlightPlan(
            track, doc.plan.hold_s, doc.plan.land, land_at, doc.plan.clearance_margin,
            TimingSpec(
                start_ramp_s=doc.plan.start_ramp_s,
                governor=doc.plan.governor,
                error_start_m=doc.plan.governor_error_start * s.max_tracking_error,
                error_full_m=doc.plan.governor_error_full * s.max_tracking_error,
                min_rate=doc.plan.governor_min_rate,
                slew_per_s=doc.plan.governor_slew,
                measure=doc.plan.governor_measure,
            ),
        ),
        estimation=_estimation(doc, path),
        origin=origin,
        origin_source=source,
        rally=tuple((r.point[0], r.point[1], r.point[2]) for r in doc.rally),
    )


#: s added to the stopping time for the autopilot to take a Hold after the station asks
HOLD_LATENCY_S = 0.2


def _stop_time(model: QuadModel, delta: float) -> float:
    """Seconds of flight at the current horizontal speed that a stop costs: the slowest
    horizontal velocity loop's time constant (a first-order loop commanded to rest covers
    v tau), plus two control periods (telemetry age + the step) and :data:`HOLD_LATENCY_S`."""
    S = np.asarray(model.S, dtype=float)
    diag = np.diag(S)[:2] if S.ndim == 2 else S[:2]
    tau = max(-1.0 / float(d) for d in diag if d < 0) if np.any(diag < 0) else 1.0
    return float(tau + 2.0 * delta + HOLD_LATENCY_S)


def _estimation(doc: MissionFile, path: Path) -> EstimationSpec:
    """[controller] disturbance_estimate / disturbance_time_constant / delay_compensation."""
    c, delay = doc.controller, float(doc.vehicle.delay)
    comp = delay > 0 if c.delay_compensation is None else bool(c.delay_compensation)
    if comp and delay <= 0:
        raise MissionError(
            path, "controller.delay_compensation",
            "true needs a transport delay: set [vehicle] delay > 0 s (gcs identify --delay)",
        )
    return EstimationSpec(c.disturbance_estimate, float(c.disturbance_time_constant),
                          delay if comp else 0.0)


def load_mission(path: str | Path, origin: GeoPoint | None = None) -> Mission:
    """Read and validate a mission file; raises MissionError (one line: file, key, problem).
    ``origin``: the vehicle's, for an ``[origin] source = ...`` mission (:func:`parse_mission`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(path, "", f"cannot read: {_read_error(exc)}") from None
    return parse_mission(text, path, origin)


def _read_error(exc: OSError | UnicodeDecodeError) -> str:
    """Why a mission file could not be read, in words (no errno, no repeated path)."""
    if isinstance(exc, UnicodeDecodeError):
        return f"not a UTF-8 text file (byte 0x{exc.object[exc.start]:02x} at offset {exc.start})"
    if isinstance(exc, FileNotFoundError):
        return "no such file"
    if isinstance(exc, IsADirectoryError):
        return "is a directory, not a mission file"
    if isinstance(exc, PermissionError):
        return "permission denied"
    return exc.strerror or str(exc)


def load_vehicle(path: str | Path) -> VehicleSpec:
    """Only the [vehicle] section (what sitl-mock --mission needs), validated."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(path, "", f"cannot read mission: {_read_error(exc)}") from None
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(path, "", f"cannot read mission: invalid TOML: {exc}") from None
    try:
        v = VehicleSection.model_validate(data.get("vehicle", {}))
        return VehicleSpec(
            v.to_model(), v.takeoff_altitude, v.takeoff_speed, v.land_speed, v.delay
        )
    except ValidationError as exc:
        err = _first_error(path, exc)
        raise MissionError(
            path, "vehicle." + err.key if err.key else "vehicle", err.message
        ) from None
    except ValueError as exc:
        raise MissionError(path, "vehicle", str(exc)) from None
