"""Mission files (TOML): schema, validation and conversion to controller objects.

Frames and units: positions are local ENU metres from home (x east, y north, z up), yaw in
degrees in the file (CCW from east) and radians inside. Converted to MAVLink NED/FRD only by
``controller.frames`` at the link boundary. Schema: ``missions/README.md``.

Every error is a :class:`MissionError` whose text is one line: ``FILE: key.path: what is wrong``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Annotated, TypeVar

import numpy as np
from pydantic import Field, ValidationError, field_validator, model_validator

from controller.fences import Fence
from controller.geodetic import GeoPoint
from controller.lyapunov import LbscGains
from controller.model import QuadModel
from controller.nmpc_config import (
    DEFAULT_Q,
    ConstraintNearObstacles,
    InfeasibleConstraint,
    NmpcConfig,
    Solver,
)
from controller.obstacles import Obstacle, ObstacleShape
from controller.reference import Reference
from gcs.mission_geo import (
    FenceSection,
    GeoError,
    OriginSection,
    OriginSource,
    RallySection,
    localize,
)
from gcs.mission_trajectory import (  # noqa: F401  (re-exported: the schema's sections)
    NonNegFloat,
    PosFloat,
    TrajectoryKind,
    TrajectorySection,
    Vec3,
    YawMode,
    YawSection,
)
from gcs.validation import (
    ConfigError,
    StrictModel,
    error_from,
    parse_toml,
    read_text,
    validate,
)

Vec4 = Annotated[list[float], Field(min_length=4, max_length=4)]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]

T = TypeVar("T")

#: what ends an unknown key's message
SCHEMA = "the mission schema; see missions/README.md"


class AbortAction(StrEnum):
    """``[safety] abort_action``: what a tripped safety limit asks the autopilot for."""

    HOLD = "hold"
    LAND = "land"


class GovernorMeasure(StrEnum):
    """``[plan] governor_measure``: how far behind the reference the vehicle is
    (``gcs.engine.progress``)."""

    #: along the path: max(0, (p_r - p) . t_r)
    LAG = "lag"
    #: the tracking error |p_r - p|
    ERROR = "error"


class MissionError(ConfigError):
    """A mission (or fleet) file is unreadable or invalid; ``str()`` is one line naming file
    and key."""


def _finite(values: list[float] | float, name: str) -> None:
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite numbers")


class VehicleSection(StrictModel):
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


class ObstacleSection(StrictModel):
    """[[obstacles]]: centre ENU m, physical radius m, safety radius r_s m (>= radius)."""

    name: str = ""
    shape: ObstacleShape = ObstacleShape.SPHERE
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


#: The mission's default input weight R (forward, left, up, yaw rate): docs/sitl.md.
DEFAULT_MISSION_R = (1.0, 1.0, 1.0, 0.1)


class ControllerSection(StrictModel):
    """[controller]: NMPC parameters (paper notation)."""

    horizon: Annotated[int, Field(ge=1, le=400)] = 20
    delta: PosFloat = 0.05  # s
    Q: float | list[float] = list(DEFAULT_Q)  # diagonal
    # diagonal; 1 on the translational commands: with 0.1 the NMPC is a ~10 1/s position loop
    # that limit-cycles against a real vehicle's velocity loop (ArduCopter's vertical axis,
    # PX4 SIH's lateral one: docs/sitl.md "Input weight")
    R: float | list[float] = Field(default_factory=lambda: list(DEFAULT_MISSION_R))
    Q_terminal: float | list[float] | None = None  # diagonal
    alpha1: PosFloat = 1.0
    alpha2: PosFloat = 1.0
    obstacle_lambda: NonNegFloat = 50.0
    obstacle_k: PosFloat = 5.0
    solver: Solver = Solver.FAST
    stability_constraint: bool = True
    # (1d) handling (controller.nmpc): "enforce" + "fallback" is the paper as written
    constraint_near_obstacles: ConstraintNearObstacles = ConstraintNearObstacles.RELEASE
    infeasible_constraint: InfeasibleConstraint = InfeasibleConstraint.RELAX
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
    # the reported velocity held to the reported position (controller.velocity_bias)
    velocity_bias_estimate: bool = False
    velocity_bias_time_constant: Annotated[float, Field(gt=0, le=60, allow_inf_nan=False)] = 2.0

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

    def to_config(self) -> NmpcConfig:
        """The NMPC's settings: every key given (or defaulted here) that is an
        :class:`NmpcConfig` field under its own name, plus the three the file names
        differently (``horizon`` -> ``N``, ``alpha1``/``alpha2`` -> ``gains``, ``deadline_ms``
        -> ``deadline_s``); a key left out (None) takes NmpcConfig's default, and
        :data:`STATION_KEYS` are the tracking loop's, not the controller's."""
        kwargs = self.model_dump(exclude=STATION_KEYS | _RENAMED, exclude_none=True)
        kwargs["N"] = self.horizon
        kwargs["gains"] = LbscGains(self.alpha1, self.alpha2)
        if self.deadline_ms is not None:
            kwargs["deadline_s"] = self.deadline_ms / 1000.0
        return NmpcConfig(**kwargs)


#: [controller] keys of the station's tracking loop (``gcs.engine.tracking``), not NmpcConfig's
STATION_KEYS = frozenset({"disturbance_estimate", "disturbance_time_constant",
                          "delay_compensation", "velocity_bias_estimate",
                          "velocity_bias_time_constant"})
#: [controller] keys :meth:`ControllerSection.to_config` maps onto differently named fields
_RENAMED = frozenset({"horizon", "alpha1", "alpha2", "deadline_ms"})


class SafetySection(StrictModel):
    """[safety]: limits enforced by the GCS safety monitor (ENU m, s)."""

    geofence_min: Vec3 = [-20.0, -20.0, -0.5]
    geofence_max: Vec3 = [20.0, 20.0, 10.0]
    max_altitude: PosFloat = 10.0
    max_tracking_error: PosFloat = 3.0
    telemetry_timeout_s: PosFloat = 0.5
    abort_action: AbortAction = AbortAction.LAND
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


class PlanSection(StrictModel):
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
    governor_measure: GovernorMeasure = GovernorMeasure.LAG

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


class MissionFile(StrictModel):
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
    #: hold the reported velocity to the reported position (controller.velocity_bias), with
    #: this time constant (s)
    velocity_bias_estimate: bool = False
    velocity_bias_time_constant_s: float = 2.0


@dataclass(frozen=True)
class SafetyLimits:
    """GCS safety limits: geofence box (ENU m), altitude (m), tracking error (m), staleness (s)."""

    geofence_min: np.ndarray
    geofence_max: np.ndarray
    max_altitude: float
    max_tracking_error: float
    telemetry_timeout_s: float
    abort_action: AbortAction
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
    measure: GovernorMeasure = GovernorMeasure.LAG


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
    trajectory_type: TrajectoryKind
    obstacles: list[Obstacle]
    controller: NmpcConfig
    safety: SafetyLimits
    plan: FlightPlan
    estimation: EstimationSpec = EstimationSpec()
    #: the geographic origin of the local frame (None: a local-ENU mission)
    origin: GeoPoint | None = None
    #: where it came from ("explicit", "home_position", "gps_global_origin"; None without one)
    origin_source: OriginSource | None = None
    #: rally points (ENU m), kept for export and shown by gcs check
    rally: tuple[tuple[float, float, float], ...] = ()


def parse_mission(
    text: str, path: str | Path = "<mission>", origin: GeoPoint | None = None
) -> Mission:
    """Validate TOML text and build the controller objects; raises MissionError.
    ``origin``: the vehicle's origin (``gcs.geo_origin``) for a mission whose ``[origin]``
    names a vehicle source; an explicit ``[origin]`` in the file wins."""
    path = Path(path)
    data = parse_toml(text, path, MissionError)
    try:
        data, origin, source = localize(data, origin)
    except GeoError as exc:
        raise MissionError(path, exc.key, exc.message) from None
    except ValidationError as exc:  # the [origin] table itself
        raise error_from(exc, data.get("origin"), path, MissionError, SCHEMA, "origin") from None
    doc = validate(MissionFile, data, path, MissionError, SCHEMA)
    model = _built(path, "vehicle", doc.vehicle.to_model)
    reference = _built(path, "trajectory", doc.trajectory.to_reference)
    config = _built(path, "controller", doc.controller.to_config)
    v = doc.vehicle
    return Mission(
        name=doc.name,
        description=doc.description,
        path=path,
        text=text,
        vehicle=VehicleSpec(model, v.takeoff_altitude, v.takeoff_speed, v.land_speed, v.delay),
        reference=reference,
        trajectory_type=doc.trajectory.type,
        obstacles=[
            Obstacle(tuple(o.center), o.radius, o.safety_radius, o.shape, o.name or f"obstacle{i}")
            for i, o in enumerate(doc.obstacles)
        ],
        controller=config,
        safety=_safety_limits(doc, model, config.delta),
        plan=_flight_plan(doc, path, reference),
        estimation=_estimation(doc, path),
        origin=origin,
        origin_source=source,
        rally=tuple((r.point[0], r.point[1], r.point[2]) for r in doc.rally),
    )


def _built(path: Path, key: str, build: Callable[[], T]) -> T:
    """``build()``, its ValueError as the MissionError of section ``key``."""
    try:
        return build()
    except ValueError as exc:
        raise MissionError(path, key, str(exc)) from None


def _track_duration(doc: MissionFile, path: Path, reference: Reference) -> float:
    """Tracking time (s): [plan] duration, laps x the lap, or one lap; at least delta."""
    plan, kind = doc.plan, doc.trajectory.type
    if plan.duration is not None:
        track = plan.duration
    elif plan.laps is not None:
        if not reference.duration:
            raise MissionError(
                path, "plan.laps", f"trajectory '{kind}' has no lap length; use plan.duration"
            )
        track = plan.laps * reference.duration
    elif reference.duration:
        track = reference.duration
    else:
        raise MissionError(path, "plan.duration", f"needed for trajectory '{kind}' (s)")
    if track < doc.controller.delta:
        raise MissionError(path, "plan.duration", f"tracking time {track} s is shorter than delta")
    return track


def _land_at(doc: MissionFile, path: Path) -> tuple[float, float] | None:
    """[plan] land_at (ENU m), inside the geofence box horizontally."""
    s, at = doc.safety, doc.plan.land_at
    if at is None:
        return None
    land_at = (at[0], at[1])
    if not all(
        lo < v < hi
        for v, lo, hi in zip(land_at, s.geofence_min[:2], s.geofence_max[:2], strict=True)
    ):
        raise MissionError(
            path,
            "plan.land_at",
            f"{list(land_at)} is outside the geofence (x in [{s.geofence_min[0]:g}, "
            f"{s.geofence_max[0]:g}], y in [{s.geofence_min[1]:g}, {s.geofence_max[1]:g}] m)",
        )
    return land_at


def _flight_plan(doc: MissionFile, path: Path, reference: Reference) -> FlightPlan:
    """[plan] as the engine flies it (governor thresholds in metres of tracking error)."""
    plan, e_max = doc.plan, doc.safety.max_tracking_error
    return FlightPlan(
        _track_duration(doc, path, reference), plan.hold_s, plan.land, _land_at(doc, path),
        plan.clearance_margin,
        TimingSpec(
            start_ramp_s=plan.start_ramp_s,
            governor=plan.governor,
            error_start_m=plan.governor_error_start * e_max,
            error_full_m=plan.governor_error_full * e_max,
            min_rate=plan.governor_min_rate,
            slew_per_s=plan.governor_slew,
            measure=plan.governor_measure,
        ),
    )


def _safety_limits(doc: MissionFile, model: QuadModel, delta: float) -> SafetyLimits:
    """[safety] and [[fences]] as the safety monitor applies them."""
    s = doc.safety
    return SafetyLimits(
        np.array(s.geofence_min),
        np.array(s.geofence_max),
        s.max_altitude,
        s.max_tracking_error,
        s.telemetry_timeout_s,
        s.abort_action,
        tuple(f.to_fence(i) for i, f in enumerate(doc.fences)),
        float(s.fence_margin),
        _stop_time(model, delta),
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
                          delay if comp else 0.0, c.velocity_bias_estimate,
                          float(c.velocity_bias_time_constant))


def load_mission(path: str | Path, origin: GeoPoint | None = None) -> Mission:
    """Read and validate a mission file; raises MissionError (one line: file, key, problem).
    ``origin``: the vehicle's, for an ``[origin] source = ...`` mission (:func:`parse_mission`)."""
    path = Path(path)
    return parse_mission(read_text(path, MissionError), path, origin)


def load_vehicle(path: str | Path) -> VehicleSpec:
    """Only the [vehicle] section (what sitl-mock --mission needs), validated."""
    path = Path(path)
    text = read_text(path, MissionError, " mission")
    data = parse_toml(text, path, MissionError, " mission")
    v = validate(VehicleSection, data.get("vehicle", {}), path, MissionError, SCHEMA, "vehicle")
    try:
        return VehicleSpec(
            v.to_model(), v.takeoff_altitude, v.takeoff_speed, v.land_speed, v.delay
        )
    except ValueError as exc:
        raise MissionError(path, "vehicle", str(exc)) from None
