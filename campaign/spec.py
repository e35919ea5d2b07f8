"""Campaign spec files (TOML): schema, validation, and the per-trial mission variant.

A spec names one or more mission files (paths relative to the spec file), the mode (``sim``:
``controller.simulate`` offline; ``mock``: ``gcs run`` against the bundled sitl-mock), the
factors and how to sample them (``grid`` over listed values, or ``random`` draws from lists and
ranges with a seed). Schema and units: campaigns/README.md.

Every error is a :class:`SpecError` whose text is one line: ``FILE: key.path: what is wrong``;
the CLI exits 2 on it.

Factors (all optional; absent = no disturbance):

* ``wind`` [vx, vy, vz] ENU m/s, a constant wind on the plant;
* ``gust`` sigma m/s per ENU axis, Ornstein-Uhlenbeck gusts with 2 s correlation time (the
  mock's model);
* ``mismatch`` fraction F > -1: the true plant's S and F are the model's x (1 + F);
* ``noise`` sigma (m, m/s) of Gaussian noise on the measured position and velocity;
* ``loss`` fraction in [0, 1) of lost messages;
* ``latency_ms`` one-way delay (ms, vehicle time);
* ``start_offset`` [dx, dy, dz] ENU m: the vehicle starts this far from the reference's start
  (see :func:`mission_variant`);
* ``controller.<key>``: override of a mission ``[controller]`` key (``horizon``, ``solver``,
  ``constraint_near_obstacles``, ...), listed values only;
* ``plant`` (mock mode only): the bundled mock's vehicle plant, listed preset names
  (``model``, ``px4``, ``racer``: ``sitl-mock --plant``, passed as ``--mock-option plant=``);
  ``mismatch`` applies to ``model`` only.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import tomli_w
from pydantic import Field, model_validator

from gcs.mission import MissionError, parse_mission
from gcs.validation import ConfigError, StrictModel, parse_toml, read_text, validate

#: Scalar factors: name -> (lower bound, inclusive?, upper bound or None, unit).
SCALAR_FACTORS: dict[str, tuple[float, bool, float | None, str]] = {
    "gust": (0.0, True, None, "m/s"),
    "mismatch": (-1.0, False, None, "fraction"),
    "noise": (0.0, True, None, "m, m/s"),
    "loss": (0.0, True, 1.0, "fraction"),
    "latency_ms": (0.0, True, None, "ms"),
}
#: 3-vector factors (ENU).
VECTOR_FACTORS: dict[str, str] = {"wind": "m/s", "start_offset": "m"}
#: Named-level factors (strings; listed values only) and the mode that can fly them.
CHOICE_FACTORS: dict[str, str] = {"plant": "mock"}
FACTOR_NAMES = tuple(VECTOR_FACTORS) + tuple(SCALAR_FACTORS) + tuple(CHOICE_FACTORS)
#: Value of a factor that the spec does not list.
FACTOR_DEFAULTS: dict[str, Any] = {
    "wind": [0.0, 0.0, 0.0],
    "start_offset": [0.0, 0.0, 0.0],
    "gust": 0.0,
    "mismatch": 0.0,
    "noise": 0.0,
    "loss": 0.0,
    "latency_ms": 0.0,
}


#: what ends an unknown key's message
SCHEMA = "the campaign schema; see campaigns/README.md"


class SpecError(ConfigError):
    """A campaign spec is unreadable or invalid; ``str()`` is one line naming file and key."""


class CampaignMode(StrEnum):
    """``mode``: how each trial flies."""

    #: ``controller.simulate`` offline
    SIM = "sim"
    #: ``gcs run`` against the bundled sitl-mock
    MOCK = "mock"


class SamplingMethod(StrEnum):
    """``[sampling] method``."""

    #: every combination of the listed values
    GRID = "grid"
    #: ``trials`` draws per mission
    RANDOM = "random"


class Factor(StrictModel):
    """One factor: ``values`` (a list of levels) or ``min`` and ``max`` (uniform draws, random
    sampling only). Element types are checked per factor by :func:`_check_factor`."""

    values: Annotated[list[Any], Field(min_length=1)] | None = None
    min: float | list[float] | None = None
    max: float | list[float] | None = None

    @model_validator(mode="after")
    def _one_form(self) -> Factor:
        has_range = self.min is not None or self.max is not None
        if self.values is not None and has_range:
            raise ValueError("give values, or min and max, not both")
        if self.values is None and not has_range:
            raise ValueError("give values = [...] or min and max")
        if has_range and (self.min is None or self.max is None):
            raise ValueError("a range needs both min and max")
        return self


class SamplingSection(StrictModel):
    """[sampling]: ``grid`` = every combination of the listed values (x ``repeats`` seeds);
    ``random`` = ``trials`` draws per mission."""

    method: SamplingMethod = SamplingMethod.GRID
    trials: Annotated[int, Field(ge=1, le=1_000_000)] | None = None
    repeats: Annotated[int, Field(ge=1, le=10_000)] = 1

    @model_validator(mode="after")
    def _trials_for_random(self) -> SamplingSection:
        if self.method == SamplingMethod.RANDOM and self.trials is None:
            raise ValueError("method 'random' needs trials (draws per mission)")
        if self.method == SamplingMethod.GRID and self.trials is not None:
            raise ValueError("trials applies to method 'random'; grid size = product of values")
        return self


class MockClock(StrEnum):
    """How a mock-mode trial's vehicle keeps time (docs/lockstep.md)."""

    #: on the station's lockstep grants: as fast as the CPU allows, a function of the seed
    LOCKSTEP = "lockstep"
    #: on the wall clock at ``speed`` x real time
    WALL = "wall"


class MockSection(StrictModel):
    """[mock]: mock-mode settings: ``clock`` (``wall`` unless given; ``lockstep``: trials as
    fast as the CPU allows, the same every run) and, on the wall clock, ``speed``."""

    clock: MockClock = MockClock.WALL
    speed: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)] = 4.0

    @model_validator(mode="after")
    def _speed_on_the_wall_clock(self) -> MockSection:
        if self.clock == MockClock.LOCKSTEP and "speed" in self.model_fields_set:
            raise ValueError("speed applies to clock = 'wall'; a lockstep trial runs as fast "
                             "as the CPU allows")
        return self


class SpecFile(StrictModel):
    """The whole TOML document."""

    name: Annotated[str, Field(min_length=1, max_length=80, pattern=r"^[A-Za-z0-9_.-]+$")]
    description: str = ""
    mode: CampaignMode
    missions: Annotated[list[str], Field(min_length=1)]
    seed: Annotated[int, Field(ge=0, lt=2**63)] = 0
    timeout_s: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 600.0
    max_retries: Annotated[int, Field(ge=0, le=10)] = 1
    keep_worst: Annotated[int, Field(ge=0, le=1000)] = 5
    sampling: SamplingSection = SamplingSection()
    mock: MockSection = MockSection()
    factors: dict[str, Any] = {}


@dataclass(frozen=True)
class FactorSpec:
    """A validated factor: ``values`` (levels) or ``low``/``high`` (uniform range)."""

    name: str  # "wind", "gust", ..., or "controller.horizon"
    values: tuple[Any, ...] | None
    low: Any = None
    high: Any = None

    @property
    def is_range(self) -> bool:
        return self.values is None


@dataclass(frozen=True)
class MissionSource:
    """A mission named by the spec: its path (as resolved) and text."""

    key: str  # spec key, e.g. "missions[0]"
    path: Path
    text: str
    name: str


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign spec."""

    path: Path
    text: str
    name: str
    description: str
    mode: CampaignMode
    missions: tuple[MissionSource, ...]
    seed: int
    timeout_s: float
    max_retries: int
    keep_worst: int
    method: SamplingMethod
    trials: int | None
    repeats: int
    speed: float
    factors: tuple[FactorSpec, ...] = field(default_factory=tuple)
    #: mock mode: fly each trial in lockstep (``[mock] clock = "lockstep"``)
    lockstep: bool = False

    @property
    def sha(self) -> str:
        """SHA-256 of the spec text and every mission text: a results table belongs to it."""
        h = hashlib.sha256(self.text.encode())
        for m in self.missions:
            h.update(m.text.encode())
        return h.hexdigest()

    @property
    def controller_keys(self) -> tuple[str, ...]:
        return tuple(f.name.split(".", 1)[1] for f in self.factors if f.name.startswith("ctrl."))


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _check_scalar(name: str, v: Any) -> str | None:
    lo, lo_incl, hi, unit = SCALAR_FACTORS[name]
    if not _number(v):
        return f"must be a finite number ({unit}), got {v!r}"
    if (v < lo) or (v == lo and not lo_incl):
        return f"must be {'>=' if lo_incl else '>'} {lo:g} ({unit}), got {v!r}"
    if hi is not None and v >= hi:
        return f"must be < {hi:g} ({unit}), got {v!r}"
    return None


def _check_vector(v: Any) -> str | None:
    if not (isinstance(v, list) and len(v) == 3 and all(_number(a) for a in v)):
        return f"must be 3 finite numbers [x, y, z] (ENU), got {v!r}"
    return None


def _check_factor(path: Path, name: str, raw: Any, method: str) -> FactorSpec:
    key = f"factors.{name}"
    if not isinstance(raw, dict):
        raise SpecError(path, key, "must be a table: { values = [...] } or { min = .., max = .. }")
    f = validate(Factor, raw, path, SpecError, SCHEMA, key)
    check = _check_vector if name in VECTOR_FACTORS else (lambda v: _check_scalar(name, v))
    if f.values is not None:
        for i, v in enumerate(f.values):
            err = check(v)
            if err:
                raise SpecError(path, f"{key}.values[{i}]", err)
        vals = tuple([float(a) for a in v] if isinstance(v, list) else float(v) for v in f.values)
        return FactorSpec(name, vals)
    if method == SamplingMethod.GRID:
        raise SpecError(path, f"{key}.min", "grid sampling needs values = [...], not a range")
    for bound, v in (("min", f.min), ("max", f.max)):
        err = check(v)
        if err:
            raise SpecError(path, f"{key}.{bound}", err)
    lo, hi = f.min, f.max
    lo_l = lo if isinstance(lo, list) else [lo]
    hi_l = hi if isinstance(hi, list) else [hi]
    if any(a > b for a, b in zip(lo_l, hi_l, strict=True)):
        raise SpecError(path, f"{key}.max", f"must be >= min on every component ({lo} > {hi})")
    if name == "loss" and hi is not None and float(hi) >= 1.0:  # pragma: no cover - checked
        raise SpecError(path, f"{key}.max", "must be < 1")
    conv = (lambda v: [float(a) for a in v]) if name in VECTOR_FACTORS else float
    return FactorSpec(name, None, conv(lo), conv(hi))


def _check_plant_factor(path: Path, raw: Any, mode: str) -> FactorSpec:
    """``plant = { values = ["model", "px4", ...] }``: mock mode only; each level a plant
    preset name as ``sitl-mock --plant`` takes it (checked by the product launcher)."""
    key = "factors.plant"
    if mode != CHOICE_FACTORS["plant"]:
        raise SpecError(
            path, key,
            f"applies to mode \"mock\" only (the bundled sitl-mock's --plant); mode {mode!r} "
            "flies the mission's own first-order model",
        )
    if not isinstance(raw, dict) or set(raw) != {"values"}:
        raise SpecError(path, key, 'plants take a list of names: { values = ["model", "px4"] }')
    vals = raw["values"]
    if not isinstance(vals, list) or not vals:
        raise SpecError(path, f"{key}.values", "must be a non-empty list of plant names")
    # lazy: the mock's option parser (sitl_mock.cli, the whole mock, pymavlink) only for a
    # spec with a plant factor; Ray workers import this module too
    from sitl_mock.launcher import check_options

    for i, v in enumerate(vals):
        where = f"{key}.values[{i}]"
        if not isinstance(v, str) or not v.strip():
            raise SpecError(path, where, f"must be a plant name (string), got {v!r}")
        if v.endswith(".toml"):
            raise SpecError(path, where, f"plant files are not supported here, got {v!r}; "
                            "give a preset name")
        try:
            check_options(plant=v)
        except ValueError as exc:
            raise SpecError(path, where, str(exc).removeprefix("--plant: ")) from None
    return FactorSpec("plant", tuple(vals))


def _check_controller_factor(path: Path, name: str, raw: Any) -> FactorSpec:
    key = f"factors.controller.{name}"
    if not isinstance(raw, dict) or set(raw) != {"values"}:
        raise SpecError(path, key, "controller variants take a list: { values = [...] }")
    vals = raw["values"]
    if not isinstance(vals, list) or not vals:
        raise SpecError(path, f"{key}.values", "must be a non-empty list")
    return FactorSpec(f"ctrl.{name}", tuple(vals))


def mission_variant(base_text: str, params: dict[str, Any]) -> str:
    """The mission TOML a trial flies: ``base_text`` with the trial's controller overrides
    (``params["controller"]``: [controller] keys) and its start offset applied.

    A start offset [dx, dy, dz] (ENU m) puts the vehicle there relative to the reference's
    start: dx, dy shift the whole scene — trajectory positions (``position``, ``start``,
    ``end``, ``center``, ``points``, ``yaw.point``), obstacle centres and the geofence — by
    (-dx, -dy), so the reference, obstacles and limits keep their relation to each other while
    the vehicle, which takes off at home, starts (dx, dy) off; dz raises the take-off altitude
    (``vehicle.takeoff_altitude``, the height the mission starts from) by dz."""
    doc = parse_toml(base_text, Path("<mission>"), SpecError)
    ctrl = params.get("controller") or {}
    if ctrl:
        doc.setdefault("controller", {}).update(ctrl)
    dx, dy, dz = (float(a) for a in params.get("start_offset", (0.0, 0.0, 0.0)))
    if dx or dy:
        def shift(p: Any) -> Any:
            return [float(p[0]) - dx, float(p[1]) - dy, *p[2:]]

        tr = doc.get("trajectory", {})
        for k in ("position", "start", "end", "center"):
            if isinstance(tr.get(k), list) and len(tr[k]) == 3:
                tr[k] = shift(tr[k])
        if isinstance(tr.get("points"), list):
            tr["points"] = [shift(p) if isinstance(p, list) else p for p in tr["points"]]
        yaw = tr.get("yaw")
        if isinstance(yaw, dict) and isinstance(yaw.get("point"), list):
            yaw["point"] = shift(yaw["point"])
        for ob in doc.get("obstacles", []):
            if isinstance(ob, dict) and isinstance(ob.get("center"), list):
                ob["center"] = shift(ob["center"])
        safety = doc.setdefault("safety", {})
        safety["geofence_min"] = shift(safety.get("geofence_min", [-20.0, -20.0, -0.5]))
        safety["geofence_max"] = shift(safety.get("geofence_max", [20.0, 20.0, 10.0]))
    if dz:
        veh = doc.setdefault("vehicle", {})
        veh["takeoff_altitude"] = float(veh.get("takeoff_altitude", 1.5)) + dz
    if not ctrl and not (dx or dy or dz):
        return base_text
    return tomli_w.dumps(doc)


def _check_plant_mismatch(path: Path, factors: list[FactorSpec]) -> None:
    """The mock's --mismatch scales the paper's model: it cannot combine with another plant."""
    by = {f.name: f for f in factors}
    plant, mismatch = by.get("plant"), by.get("mismatch")
    if plant is None or mismatch is None:
        return
    others = [v for v in plant.values or () if v != "model"]
    nonzero = mismatch.is_range or any(float(v) != 0.0 for v in mismatch.values or ())
    if others and nonzero:
        raise SpecError(
            path, "factors.mismatch",
            f"applies to plant \"model\" only (sitl-mock --mismatch), but factors.plant "
            f"lists {others[0]!r}; vary the plant's own parameters instead",
        )


def parse_spec(text: str, path: str | Path = "<spec>") -> CampaignSpec:
    """Validate spec TOML text (missions resolved relative to ``path``); raises SpecError."""
    path = Path(path)
    doc = validate(SpecFile, parse_toml(text, path, SpecError), path, SpecError, SCHEMA)
    factors: list[FactorSpec] = []
    for name, raw in doc.factors.items():
        if name == "controller":
            if not isinstance(raw, dict) or not raw:
                raise SpecError(path, "factors.controller", "must be a table of [controller] keys")
            for cname, craw in raw.items():
                factors.append(_check_controller_factor(path, cname, craw))
        elif name in CHOICE_FACTORS:
            factors.append(_check_plant_factor(path, raw, doc.mode))
        elif name in FACTOR_NAMES:
            factors.append(_check_factor(path, name, raw, doc.sampling.method))
        else:
            raise SpecError(
                path, f"factors.{name}",
                f"unknown factor (one of {', '.join(FACTOR_NAMES)}, controller.<key>)",
            )
    _check_plant_mismatch(path, factors)
    missions: list[MissionSource] = []
    for i, rel in enumerate(doc.missions):
        mpath = Path(rel) if Path(rel).is_absolute() else path.parent / rel
        key = f"missions[{i}]"
        try:
            mtext = read_text(mpath, SpecError, f" mission {rel!r}")
        except SpecError as exc:
            raise SpecError(path, key, exc.message) from None
        try:
            mission = parse_mission(mtext, mpath)
        except MissionError as exc:
            raise SpecError(path, key, f"invalid mission: {exc}") from None
        missions.append(MissionSource(key, mpath, mtext, mission.name))
        # every start offset level (or range end) must make a valid mission
        for f in factors:
            if f.name != "start_offset":
                continue
            cands = ([(f"values[{j}]", v) for j, v in enumerate(f.values)] if f.values
                     else [("min", f.low), ("max", f.high)])
            for sub, v in cands:
                try:
                    parse_mission(mission_variant(mtext, {"start_offset": v}), mpath)
                except MissionError as exc:
                    raise SpecError(path, f"factors.start_offset.{sub}",
                                    f"invalid for {rel}: {exc.key}: {exc.message}") from None
        # every controller variant level must make a valid mission
        for f in factors:
            if not f.name.startswith("ctrl."):
                continue
            cname = f.name.split(".", 1)[1]
            for j, v in enumerate(f.values or ()):
                try:
                    parse_mission(mission_variant(mtext, {"controller": {cname: v}}), mpath)
                except (MissionError, TypeError, ValueError) as exc:
                    msg = f"{exc.key}: {exc.message}" if isinstance(exc, MissionError) else str(exc)
                    raise SpecError(
                        path, f"factors.controller.{cname}.values[{j}]",
                        f"invalid for {rel}: {msg}",
                    ) from None
    names = [m.name for m in missions]
    if len(set(names)) != len(names):
        raise SpecError(path, "missions", f"mission names must be distinct, got {names}")
    return CampaignSpec(
        path=path, text=text, name=doc.name, description=doc.description, mode=doc.mode,
        missions=tuple(missions), seed=doc.seed, timeout_s=doc.timeout_s,
        max_retries=doc.max_retries, keep_worst=doc.keep_worst, method=doc.sampling.method,
        trials=doc.sampling.trials, repeats=doc.sampling.repeats, speed=doc.mock.speed,
        factors=tuple(factors), lockstep=doc.mock.clock == MockClock.LOCKSTEP,
    )


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and validate a spec file; raises SpecError (one line: file, key, problem)."""
    path = Path(path)
    return parse_spec(read_text(path, SpecError), path)
