"""Fleet files (TOML): several vehicles, each flying its own mission, in one shared ENU frame.

Schema: ``fleets/README.md``. Frames: the fleet's shared frame is ENU metres (x east, y north,
z up) with an arbitrary origin; every vehicle has a ``home`` in it (where it stands on the
ground). Each vehicle reports LOCAL_POSITION_NED relative to its own home (as PX4
multi-vehicle SITL does) and each vehicle's :class:`~gcs.mission.Mission` is built in that
vehicle's *local* frame (ENU from its home), so one :class:`FlightSession` per vehicle flies
it unchanged; ``local = shared - home``.

* An inline vehicle (``[vehicles.trajectory]``, optional ``[vehicles.vehicle]``,
  ``[vehicles.controller]``, ``[vehicles.plan]``, ``[vehicles.safety]``) gives its positions
  (trajectory, geofence, ``plan.land_at``) in the shared frame.
* A vehicle with ``mission = "FILE"`` flies that mission file as written, i.e. relative to the
  vehicle's home (a mission file's positions are always from home).
* The fleet's ``[[obstacles]]`` are in the shared frame and are added to every vehicle's
  mission (translated to its local frame).

Every error is a :class:`~gcs.mission.MissionError` with one line ``FILE: key.path: reason``;
the key path is the fleet file's (e.g. ``vehicles[1].trajectory.radius``).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import tomli_w
from pydantic import Field, field_validator, model_validator

from controller.obstacles import Obstacle, ObstacleShape
from gcs.bundled_mock import mock_options, parse_mock_options
from gcs.link.url import check_connection, same_endpoint
from gcs.mission import (
    ControllerSection,
    Mission,
    MissionError,
    ObstacleSection,
    PlanSection,
    PosFloat,
    SafetySection,
    TrajectorySection,
    Vec3,
    VehicleSection,
    load_mission,
    parse_mission,
)
from gcs.validation import StrictModel, parse_toml, read_text, validate

#: ``connection`` value that means "start the bundled sitl-mock for this vehicle".
BUNDLED_MOCK = "mock"
#: sitl-mock options a fleet sets for each vehicle itself (not ``--mock-option``, not a
#: vehicle's ``mock_options``).
FLEET_MOCK_OPTIONS = ("instance", "sysid", "home_offset", "autopilot")
#: The most vehicles a fleet file may list: every vehicle's session (link, NMPC, record) runs
#: in the one station, and 16 is the fleet size benchmarked on a 2-core machine (docs/fleet.md).
MAX_VEHICLES = 16
#: what ends an unknown key's message
SCHEMA = "the fleet schema; see fleets/README.md"


class SeparationAction(StrEnum):
    """``[fleet] on_separation_loss``: what every vehicle is commanded on a breach."""

    HOLD_ALL = "hold_all"
    LAND_ALL = "land_all"


class Yielding(StrEnum):
    """``[fleet] yielding``: who avoids whom."""

    #: every vehicle avoids every other
    MUTUAL = "mutual"
    #: each vehicle avoids only those listed before it
    PRIORITY = "priority"


class MockDialect(StrEnum):
    """``[[vehicles]] autopilot``: which autopilot the bundled mock speaks as."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"


#: What to do on a separation breach (every vehicle is commanded the same).
SEPARATION_ACTIONS = tuple(a.value for a in SeparationAction)
#: Top-level keys that make a TOML document a fleet file rather than a mission file.
FLEET_KEYS = ("vehicles", "fleet")

Name = Annotated[str, Field(min_length=1, max_length=40, pattern=r"^[A-Za-z0-9_.]+$")]


class FleetSection(StrictModel):
    """[fleet]: pairwise separation (m between vehicle centres), the r_s of the potential-field
    sphere each vehicle puts around every other vehicle's predicted positions, the action on a
    breach and the cross-vehicle term's switch."""

    min_separation: PosFloat = 1.0
    safety_radius: PosFloat | None = None  # default: 1.5 x min_separation
    on_separation_loss: SeparationAction = SeparationAction.HOLD_ALL
    avoidance: bool = True  # the other vehicles' predictions as moving obstacles in each cost
    neighbour_shape: ObstacleShape = ObstacleShape.SPHERE
    yielding: Yielding = Yielding.MUTUAL
    neighbour_lambda: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None

    @model_validator(mode="after")
    def _rs_covers_separation(self) -> FleetSection:
        if self.safety_radius is not None and self.safety_radius < self.min_separation:
            raise ValueError(
                f"safety_radius ({self.safety_radius} m) must be >= min_separation "
                f"({self.min_separation} m)"
            )
        return self

    @property
    def separation_radius(self) -> float:
        """r_s (m) of the moving sphere around each neighbour's prediction."""
        return self.safety_radius if self.safety_radius is not None else 1.5 * self.min_separation


class FleetVehicleSection(StrictModel):
    """[[vehicles]]: one vehicle; either ``mission`` (a file, positions from its home) or an
    inline ``trajectory`` (positions in the shared frame) with optional model/controller/plan/
    safety sections."""

    name: Name
    connection: str = BUNDLED_MOCK
    sysid: Annotated[int, Field(ge=1, le=254)] | None = None
    autopilot: MockDialect | None = None  # the bundled mock's dialect
    #: sitl-mock options for this vehicle's bundled mock only, ``KEY=VALUE`` as
    #: ``--mock-option`` takes them (e.g. ``["blackout=20:1.5"]``: its link alone goes away)
    mock_options: list[str] = []
    home: Vec3
    mission: str | None = None
    vehicle: VehicleSection | None = None
    trajectory: TrajectorySection | None = None
    controller: ControllerSection | None = None
    plan: PlanSection | None = None
    safety: SafetySection | None = None

    @field_validator("home")
    @classmethod
    def _home_finite(cls, v: list[float]) -> list[float]:
        if not all(math.isfinite(x) for x in v):
            raise ValueError(f"home must be finite numbers (ENU m), got {v}")
        return v

    @field_validator("connection")
    @classmethod
    def _connection_form(cls, v: str) -> str:
        v = v.strip()
        if v == BUNDLED_MOCK:
            return v
        try:
            return check_connection(v)
        except ValueError as exc:
            raise ValueError(f"'{BUNDLED_MOCK}' (the bundled sitl-mock) or a pymavlink "
                             f"connection string: {exc}") from None

    @field_validator("mock_options")
    @classmethod
    def _mock_options_valid(cls, v: list[str]) -> list[str]:
        opts = mock_options(list(v))  # ValueError naming the option
        own = sorted(set(opts) & set(FLEET_MOCK_OPTIONS))
        if own:
            raise ValueError(f"{', '.join(own)}: set by the fleet for each vehicle "
                             "(instance = index, sysid, home_offset = home, autopilot)")
        return v

    @model_validator(mode="after")
    def _mock_options_for_mock(self) -> FleetVehicleSection:
        if self.mock_options and self.connection != BUNDLED_MOCK:
            raise ValueError("mock_options apply to a bundled mock (connection = \"mock\")")
        return self

    @model_validator(mode="after")
    def _autopilot_for_mock(self) -> FleetVehicleSection:
        if self.autopilot is not None and self.connection != BUNDLED_MOCK:
            raise ValueError(
                "autopilot chooses the bundled mock's dialect; a connected vehicle's autopilot "
                "is read from its HEARTBEAT"
            )
        return self

    @model_validator(mode="after")
    def _one_source(self) -> FleetVehicleSection:
        inline = [
            k
            for k in ("vehicle", "trajectory", "controller", "plan", "safety")
            if getattr(self, k) is not None
        ]
        if self.mission is not None and inline:
            raise ValueError(
                f"give either mission = FILE or inline sections, not both (found {inline})"
            )
        if self.mission is None and self.trajectory is None:
            raise ValueError("needs mission = FILE or an inline [vehicles.trajectory]")
        return self


class FleetFile(StrictModel):
    """The whole fleet TOML document."""

    name: Annotated[str, Field(min_length=1, max_length=60, pattern=r"^[A-Za-z0-9_.-]+$")]
    description: str = ""
    fleet: FleetSection = FleetSection()
    vehicles: Annotated[list[FleetVehicleSection], Field(min_length=1, max_length=MAX_VEHICLES)]
    obstacles: list[ObstacleSection] = []


@dataclass(frozen=True)
class FleetVehicle:
    """One vehicle of a validated fleet: its mission is in its local frame (from ``home``)."""

    index: int  # position in the file; also the bundled mock's --instance
    name: str
    connection: str  # BUNDLED_MOCK or a pymavlink connection string
    sysid: int
    home: np.ndarray  # (3,) ENU m in the shared frame
    mission: Mission  # local frame: positions = shared - home
    source: str  # "inline" or the mission file's path
    autopilot: MockDialect = MockDialect.PX4  # the bundled mock's dialect
    #: this vehicle's own sitl-mock options (checked), over the fleet's ``--mock-option`` ones
    mock_options: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def bundled(self) -> bool:
        return self.connection == BUNDLED_MOCK

    def to_shared(self, p_local: np.ndarray) -> np.ndarray:
        """Local ENU (from this vehicle's home) -> shared ENU; any (..., >=3) array."""
        p = np.array(p_local, dtype=float, copy=True)
        p[..., 0:3] += self.home
        return p

    def to_local(self, p_shared: np.ndarray) -> np.ndarray:
        """Shared ENU -> this vehicle's local ENU; any (..., >=3) array."""
        p = np.array(p_shared, dtype=float, copy=True)
        p[..., 0:3] -= self.home
        return p

    def reference_positions(self, ts: np.ndarray) -> np.ndarray:
        """Reference positions (n, 3), shared frame, at fleet reference times ``ts`` (s; t = 0
        is the common start of tracking). Before 0 the reference's start, after this vehicle's
        tracking time its end (where it holds)."""
        t = np.clip(np.asarray(ts, dtype=float), 0.0, self.mission.plan.track_duration_s)
        return self.mission.reference.sample_many(t).eta[:, 0:3] + self.home


@dataclass(frozen=True)
class Fleet:
    """A validated fleet file."""

    name: str
    description: str
    path: Path
    text: str
    vehicles: list[FleetVehicle]
    obstacles: list[Obstacle]  # shared frame
    min_separation: float  # m, the pairwise limit between vehicle centres
    separation_radius: float  # m, r_s of the moving sphere around each neighbour's prediction
    on_separation_loss: SeparationAction
    avoidance: bool  # the cross-vehicle potential term and the separation guard on/off
    neighbour_shape: ObstacleShape = ObstacleShape.SPHERE  # cylinder: horizontal distance only
    yielding: Yielding = Yielding.MUTUAL
    neighbour_lambda: float | None = None  # potential weight of a neighbour (None: obstacles')

    def vehicle(self, name: str) -> FleetVehicle:
        for v in self.vehicles:
            if v.name == name:
                return v
        raise KeyError(name)

    @property
    def pairs(self) -> list[tuple[FleetVehicle, FleetVehicle]]:
        """Every unordered pair, in file order; the pair key is ``"a-b"``."""
        return list(itertools.combinations(self.vehicles, 2))

    @property
    def track_duration_s(self) -> float:
        """Longest tracking time of any vehicle (s)."""
        return max(v.mission.plan.track_duration_s for v in self.vehicles)


def pair_key(a: str, b: str) -> str:
    """The ``pairs`` key of two vehicle names, ``"a-b"`` in file order."""
    return f"{a}-{b}"


def is_fleet_document(path: str | Path) -> bool:
    """True if ``path`` is TOML with a fleet's top-level keys (``vehicles`` or ``fleet``).
    Unreadable or invalid TOML is not a fleet (the mission loader reports the error)."""
    path = Path(path)
    try:
        data = parse_toml(read_text(path, MissionError), path, MissionError)
    except MissionError:
        return False
    return any(k in data for k in FLEET_KEYS)


def _shift(p: list[float], off: np.ndarray) -> list[float]:
    return [float(a + b) for a, b in zip(p, off, strict=False)]


def _shift_trajectory(t: TrajectorySection, off: np.ndarray) -> TrajectorySection:
    """The same reference translated by ``off`` (3,) m: every positional key moves."""
    upd: dict[str, Any] = {}
    for key in ("position", "start", "end", "center"):
        val = getattr(t, key, None)
        if val is not None:
            upd[key] = _shift(val, off)
    points = getattr(t, "points", None)
    if points is not None:
        upd["points"] = [_shift(p, off) for p in points]
    if t.yaw.point is not None:
        upd["yaw"] = t.yaw.model_copy(update={"point": _shift(t.yaw.point, off)})
    return t.model_copy(update=upd)


def _shift_obstacle(o: ObstacleSection, off: np.ndarray) -> dict[str, Any]:
    d = o.model_dump(mode="json")
    d["center"] = _shift(o.center, off)
    return d


def _dump(section: Any) -> dict[str, Any]:
    """The keys the file gave (and those moved by a shift), as the mission schema spells them."""
    return section.model_dump(mode="json", exclude_none=True, exclude_unset=True)


def _inline_mission_doc(
    fleet_name: str, v: FleetVehicleSection, shared_obstacles: list[ObstacleSection]
) -> dict[str, Any]:
    """The vehicle's mission in its local frame, as a mission-file document."""
    off = -np.asarray(v.home, dtype=float)
    assert v.trajectory is not None
    doc: dict[str, Any] = {
        "name": f"{fleet_name}.{v.name}",
        "description": f"vehicle {v.name} of fleet {fleet_name} (local frame: home at "
        f"{[float(x) for x in v.home]} in the fleet's frame)",
        "trajectory": _dump(_shift_trajectory(v.trajectory, off)),
        "obstacles": [_shift_obstacle(o, off) for o in shared_obstacles],
    }
    if v.vehicle is not None:
        doc["vehicle"] = _dump(v.vehicle)
    if v.controller is not None:
        doc["controller"] = _dump(v.controller)
    safety = v.safety or SafetySection()
    sd = _dump(safety)
    sd["geofence_min"] = _shift(safety.geofence_min, off)
    sd["geofence_max"] = _shift(safety.geofence_max, off)
    doc["safety"] = sd
    if v.plan is not None:
        pd = _dump(v.plan)
        if v.plan.land_at is not None:
            pd["land_at"] = _shift(v.plan.land_at, off[:2])
        doc["plan"] = pd
    return doc


def _file_mission_doc(
    fleet_path: Path,
    index: int,
    fleet_name: str,
    v: FleetVehicleSection,
    shared_obstacles: list[ObstacleSection],
) -> tuple[dict[str, Any], Path]:
    """The referenced mission file (already local to the vehicle's home) plus the fleet's
    obstacles translated into that frame."""
    assert v.mission is not None
    mpath = Path(v.mission)
    if not mpath.is_absolute():
        mpath = fleet_path.parent / mpath
    key = f"vehicles[{index}].mission"
    try:
        load_mission(mpath)  # the file's own errors, named by that file
        doc = parse_toml(read_text(mpath, MissionError), mpath, MissionError)
    except MissionError as exc:
        raise MissionError(fleet_path, key, str(exc)) from None
    off = -np.asarray(v.home, dtype=float)
    doc["name"] = f"{fleet_name}.{v.name}"
    doc["obstacles"] = list(doc.get("obstacles", [])) + [
        _shift_obstacle(o, off) for o in shared_obstacles
    ]
    return doc, mpath


def parse_fleet(text: str, path: str | Path = "<fleet>") -> Fleet:
    """Validate fleet TOML text and build every vehicle's local-frame mission; raises
    MissionError (one line naming the fleet file and key path)."""
    path = Path(path)
    data = parse_toml(text, path, MissionError)
    _check_count(data, path)
    doc = validate(FleetFile, data, path, MissionError, SCHEMA)
    sysids = _sysids(doc, path)
    _check_connections(doc, path)
    vehicles = [_vehicle(doc, path, i, v, sysids[i]) for i, v in enumerate(doc.vehicles)]
    fs = doc.fleet
    for a, b in itertools.combinations(vehicles, 2):
        d = float(np.linalg.norm(a.home[:2] - b.home[:2]))
        if d < fs.separation_radius:
            raise MissionError(
                path,
                f"vehicles[{b.index}].home",
                f"{b.name}'s home is {d:.2f} m (horizontally) from {a.name}'s: take-off and "
                f"landing columns must be at least the separation radius "
                f"{fs.separation_radius:g} m apart",
            )
    obstacles = [
        Obstacle(tuple(o.center), o.radius, o.safety_radius, o.shape, o.name or f"obstacle{i}")
        for i, o in enumerate(doc.obstacles)
    ]
    return Fleet(
        name=doc.name,
        description=doc.description,
        path=path,
        text=text,
        vehicles=vehicles,
        obstacles=obstacles,
        min_separation=fs.min_separation,
        separation_radius=fs.separation_radius,
        on_separation_loss=fs.on_separation_loss,
        avoidance=fs.avoidance,
        neighbour_shape=fs.neighbour_shape,
        yielding=fs.yielding,
        neighbour_lambda=fs.neighbour_lambda,
    )


def _check_count(data: dict[str, Any], path: Path) -> None:
    """More than :data:`MAX_VEHICLES` ``[[vehicles]]`` is refused naming the first vehicle
    over the limit (before the schema, whose message would quote every vehicle)."""
    vehicles = data.get("vehicles")
    if not isinstance(vehicles, list) or len(vehicles) <= MAX_VEHICLES:
        return
    first = vehicles[MAX_VEHICLES]
    name = first.get("name") if isinstance(first, dict) else None
    raise MissionError(
        path,
        f"vehicles[{MAX_VEHICLES}]",
        f"{len(vehicles)} vehicles listed; a fleet has at most {MAX_VEHICLES} (the first "
        f"over the limit: {name!r})" if isinstance(name, str) else
        f"{len(vehicles)} vehicles listed; a fleet has at most {MAX_VEHICLES}",
    )


def _check_connections(doc: FleetFile, path: Path) -> None:
    """No two vehicles on one connection (the same listening port, remote address or serial
    device); bundled mocks get free ports of their own."""
    for (i, a), (j, b) in itertools.combinations(enumerate(doc.vehicles), 2):
        if BUNDLED_MOCK in (a.connection, b.connection):
            continue
        if same_endpoint(a.connection, b.connection):
            raise MissionError(
                path,
                f"vehicles[{j}].connection",
                f"{b.name}'s {b.connection!r} is the same port as {a.name}'s "
                f"{a.connection!r} (vehicles[{i}]): one connection per vehicle",
            )


def _sysids(doc: FleetFile, path: Path) -> list[int]:
    """Every vehicle's system id (default index + 1); names and ids must be distinct."""
    seen_names: dict[str, int] = {}
    seen_sysids: dict[int, int] = {}
    for i, v in enumerate(doc.vehicles):
        if v.name in seen_names:
            raise MissionError(
                path, f"vehicles[{i}].name", f"{v.name!r} is already vehicles[{seen_names[v.name]}]"
            )
        seen_names[v.name] = i
        sysid = v.sysid if v.sysid is not None else i + 1
        if sysid in seen_sysids:
            raise MissionError(
                path,
                f"vehicles[{i}].sysid",
                f"system id {sysid} is already used by vehicles[{seen_sysids[sysid]}]"
                + (" (the default is index + 1)" if v.sysid is None else ""),
            )
        seen_sysids[sysid] = i
    return list(seen_sysids)


def _vehicle(doc: FleetFile, path: Path, i: int, v: FleetVehicleSection,
             sysid: int) -> FleetVehicle:
    """Vehicle ``i`` with its mission in its local frame; a mission error carries the fleet
    file's key path (the shared obstacles keep their own)."""
    if v.mission is not None:
        mdoc, source_path = _file_mission_doc(path, i, doc.name, v, doc.obstacles)
        source = str(source_path)
        n_own = len(mdoc["obstacles"]) - len(doc.obstacles)
    else:
        mdoc = _inline_mission_doc(doc.name, v, doc.obstacles)
        source, n_own = "inline", 0
    try:
        mission = parse_mission(tomli_w.dumps(mdoc), path)
    except MissionError as exc:
        key = exc.key
        if not (key.startswith("obstacles[") and n_own == 0):
            key = f"vehicles[{i}]." + key if key else f"vehicles[{i}]"
        raise MissionError(path, key, exc.message) from None
    return FleetVehicle(
        i, v.name, v.connection, sysid, np.asarray(v.home, dtype=float), _common_clock(mission),
        source, v.autopilot or MockDialect.PX4, parse_mock_options(v.mock_options),
    )


def _common_clock(mission: Mission) -> Mission:
    """The vehicle's mission with the progress governor off: in a fleet every reference runs on
    one clock (the separation check and the plans the NMPCs share are functions of that time),
    and a governor would let each vehicle's reference fall behind by its own amount. The start
    ramp stays: it maps time to reference time the same way for every vehicle."""
    timing = dataclasses.replace(mission.plan.timing, governor=False)
    return dataclasses.replace(mission, plan=dataclasses.replace(mission.plan, timing=timing))


def load_fleet(path: str | Path) -> Fleet:
    """Read and validate a fleet file; raises MissionError (one line: file, key, problem)."""
    path = Path(path)
    return parse_fleet(read_text(path, MissionError), path)
