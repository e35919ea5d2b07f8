"""The mission file's ``[trajectory]`` section: one pydantic model per reference kind, told
apart by ``type`` (a discriminated union), each building its ``controller`` reference.

Frames and units: positions ENU metres from home, times s, speeds m/s, angles in degrees in the
file (``yaw_deg`` CCW from east, ``phase_deg``), radians in the reference. Schema:
``missions/README.md``. A key of another kind (``radius`` under ``type = "hover"``) is an
unknown key of this one; a missing key of this kind is named with all the others missing
(``type 'circle' needs center, radius, period``).
"""

from __future__ import annotations

import math
from abc import abstractmethod
from enum import StrEnum
from typing import Annotated, Any, ClassVar, Literal

from pydantic import Field, model_validator

from controller import trajectories as tr
from controller.legs import Legs
from controller.reference import Reference
from gcs.validation import StrictModel

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]

#: the keys that hold positions (ENU m from home), each a point or a list of points
POSITION_KEYS = ("position", "start", "end", "center", "points")


class TrajectoryKind(StrEnum):
    """``[trajectory] type``: which reference the NMPC tracks."""

    HOVER = "hover"
    LINE = "line"
    CIRCLE = "circle"
    FIGURE_EIGHT = "figure_eight"
    HELIX = "helix"
    WAYPOINTS = "waypoints"
    ROUTE = "route"


class YawMode(StrEnum):
    """``[trajectory.yaw] mode``: how the heading reference is made."""

    #: ``yaw_deg``, constant
    FIXED = "fixed"
    #: along the path's velocity
    TANGENT = "tangent"
    #: towards ``point``
    LOOK_AT = "look_at"


class YawSection(StrictModel):
    """[trajectory.yaw]: heading reference mode."""

    mode: YawMode = YawMode.TANGENT
    yaw_deg: float = 0.0  # fixed heading, degrees CCW from east
    point: Vec3 | None = None  # look_at target, ENU m

    @model_validator(mode="after")
    def _point_for_look_at(self) -> YawSection:
        if self.mode == YawMode.LOOK_AT and self.point is None:
            raise ValueError("mode 'look_at' needs point = [x, y, z] (ENU m)")
        return self

    def to_yaw(self) -> tr.YawMode:
        """The controller's heading rule."""
        if self.mode == YawMode.FIXED:
            return tr.YawFixed(math.radians(self.yaw_deg))
        if self.mode == YawMode.TANGENT:
            return tr.YawTangent()
        return tr.YawLookAt(self.point)


class _Trajectory(StrictModel):
    """What every kind has: ``type`` and the heading ``yaw``."""

    kind: ClassVar[TrajectoryKind]
    yaw: YawSection = YawSection()

    @model_validator(mode="before")
    @classmethod
    def _needs(cls, data: Any) -> Any:
        """Every required key of this kind missing, named in one line."""
        if isinstance(data, dict):
            missing = [
                k for k, f in cls.model_fields.items()
                if f.is_required() and k != "type" and k not in data
            ]
            if missing:
                raise ValueError(f"type '{cls.kind}' needs {', '.join(missing)}")
        return data

    @abstractmethod
    def to_path(self) -> tr.Path:
        """The controller's path of this kind (positions ENU m, times s)."""

    def to_reference(self) -> Reference:
        """The full reference: this kind's path and the heading rule."""
        return tr.Trajectory(self.to_path(), self.yaw.to_yaw())


class HoverTrajectory(_Trajectory):
    """``type = "hover"``: hold ``position``."""

    kind: ClassVar[TrajectoryKind] = TrajectoryKind.HOVER
    type: Literal[TrajectoryKind.HOVER]
    position: Vec3

    def to_path(self) -> tr.Path:
        return tr.Hover(self.position)


class LineTrajectory(_Trajectory):
    """``type = "line"``: ``start`` to ``end`` in ``duration`` s or at ``max_speed`` m/s."""

    kind: ClassVar[TrajectoryKind] = TrajectoryKind.LINE
    type: Literal[TrajectoryKind.LINE]
    start: Vec3
    end: Vec3
    duration: PosFloat | None = None
    max_speed: PosFloat | None = None

    @model_validator(mode="after")
    def _one_pace(self) -> LineTrajectory:
        if (self.duration is None) == (self.max_speed is None):
            raise ValueError("type 'line' needs exactly one of duration (s) or max_speed (m/s)")
        return self

    def to_path(self) -> tr.Path:
        return tr.Line(self.start, self.end, duration=self.duration, max_speed=self.max_speed)


class CircleTrajectory(_Trajectory):
    """``type = "circle"``: ``radius`` m around ``center``, one lap per ``period`` s."""

    kind: ClassVar[TrajectoryKind] = TrajectoryKind.CIRCLE
    type: Literal[TrajectoryKind.CIRCLE]
    center: Vec3
    radius: PosFloat
    period: PosFloat
    phase_deg: float = 0.0
    clockwise: bool = False

    def to_path(self) -> tr.Path:
        return tr.Circle(self.center, self.radius, self.period,
                         phase=math.radians(self.phase_deg), clockwise=self.clockwise)


class FigureEightTrajectory(_Trajectory):
    """``type = "figure_eight"``: a lemniscate of half-width ``radius`` m, ``period`` s a lap."""

    kind: ClassVar[TrajectoryKind] = TrajectoryKind.FIGURE_EIGHT
    type: Literal[TrajectoryKind.FIGURE_EIGHT]
    center: Vec3
    radius: PosFloat
    period: PosFloat
    phase_deg: float = 0.0

    def to_path(self) -> tr.Path:
        return tr.FigureEight(self.center, self.radius, self.period,
                              phase=math.radians(self.phase_deg))


class HelixTrajectory(_Trajectory):
    """``type = "helix"``: a circle climbing at ``climb_rate`` m/s."""

    kind: ClassVar[TrajectoryKind] = TrajectoryKind.HELIX
    type: Literal[TrajectoryKind.HELIX]
    center: Vec3
    radius: PosFloat
    period: PosFloat
    climb_rate: float
    phase_deg: float = 0.0

    def to_path(self) -> tr.Path:
        return tr.Helix(self.center, self.radius, self.period, climb_rate=self.climb_rate,
                        phase=math.radians(self.phase_deg))


class WaypointsTrajectory(_Trajectory):
    """``type = "waypoints"``: a smooth path through ``points`` within ``max_speed`` m/s and
    ``max_accel`` m/s^2."""

    kind: ClassVar[TrajectoryKind] = TrajectoryKind.WAYPOINTS
    type: Literal[TrajectoryKind.WAYPOINTS]
    points: list[Vec3]
    max_speed: PosFloat
    max_accel: PosFloat | None = None

    @model_validator(mode="after")
    def _two_points(self) -> WaypointsTrajectory:
        if len(self.points) < 2:
            raise ValueError("type 'waypoints' needs at least 2 points")
        return self

    def to_path(self) -> tr.Path:
        return tr.Waypoints(self.points, max_speed=self.max_speed, max_accel=self.max_accel)


class RouteTrajectory(_Trajectory):
    """``type = "route"`` (``controller.legs``): straight legs rest to rest through ``points``,
    per-leg peak ``speeds`` (m/s; default ``max_speed``), per-point ``holds`` (s) and
    ``acceptance_radius`` (m, kept for export: the reference stops on every point; 0: the
    autopilot's default)."""

    kind: ClassVar[TrajectoryKind] = TrajectoryKind.ROUTE
    type: Literal[TrajectoryKind.ROUTE]
    points: list[Vec3]
    max_speed: PosFloat
    speeds: list[PosFloat] | None = None
    holds: list[NonNegFloat] | None = None
    acceptance_radius: list[NonNegFloat] | None = None

    @model_validator(mode="after")
    def _lengths(self) -> RouteTrajectory:
        """At least 2 points; the per-leg and per-point lists match them."""
        n = len(self.points)
        if n < 2:
            raise ValueError("type 'route' needs at least 2 points")
        for key, want in (("speeds", n - 1), ("holds", n), ("acceptance_radius", n)):
            got = getattr(self, key)
            if got is not None and len(got) != want:
                raise ValueError(f"{key} needs {want} entries for {n} points, got {len(got)}")
        return self

    def to_path(self) -> tr.Path:
        n = len(self.points)
        return Legs(self.points, self.speeds or [self.max_speed] * (n - 1), self.holds)


#: ``[trajectory]``: one of the kinds, chosen by its ``type``
TrajectorySection = Annotated[
    HoverTrajectory | LineTrajectory | CircleTrajectory | FigureEightTrajectory
    | HelixTrajectory | WaypointsTrajectory | RouteTrajectory,
    Field(discriminator="type"),
]

#: every kind's model, by kind
TRAJECTORY_MODELS: dict[TrajectoryKind, type[_Trajectory]] = {
    m.kind: m
    for m in (HoverTrajectory, LineTrajectory, CircleTrajectory, FigureEightTrajectory,
              HelixTrajectory, WaypointsTrajectory, RouteTrajectory)
}
