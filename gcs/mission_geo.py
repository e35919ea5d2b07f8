"""Geographic missions: the ``[origin]``, ``[[fences]]`` and ``[[rally]]`` sections, and the
pass that turns every geographic point of a mission file into local ENU metres.

Schema (``docs/missions-geo.md``):

* ``[origin]``: ``lat``, ``lon`` (degrees) and ``alt`` (m AMSL); or ``source =
  "home_position"`` / ``"gps_global_origin"``: the vehicle's own, read at connect
  (:mod:`gcs.geo_origin`). Without ``[origin]`` a mission is local ENU as before.
* A geographic point, wherever a position is given (trajectory ``position``, ``start``,
  ``end``, ``center``, ``points``, ``yaw.point``; obstacle ``center``; ``plan.land_at``; fence
  vertices and centres; rally points): an inline table ``{ lat, lon, alt }`` with ``alt`` in
  m above the origin (= relative to home when the origin is home), or ``{ lat, lon, amsl }``
  with ``amsl`` in m above mean sea level. 2-D places (``land_at``, fences) take
  ``{ lat, lon }``. A local ``[x, y, z]`` is still accepted next to geographic points.

The conversion is ``controller.geodetic`` (PX4's azimuthal-equidistant projection about the
origin). Points farther than :data:`MAX_ORIGIN_DISTANCE_M` from the origin are refused: the
station's frame is flat and its z is the altitude difference, as PX4's local frame.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Annotated, Any

import numpy as np
from pydantic import Field, model_validator

from controller.fences import Fence, FenceKind, self_intersection
from controller.geodetic import GeoPoint, check_lat_lon, geo_to_enu, great_circle_m
from gcs.validation import StrictModel

#: Farthest a geographic point may be from the origin (m). At 10 km the Earth's curvature
#: drops 7.8 m below the local plane, which the flat frame does not model.
MAX_ORIGIN_DISTANCE_M = 10_000.0

Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class OriginSource(StrEnum):
    """Where the mission's origin comes from."""

    EXPLICIT = "explicit"
    HOME_POSITION = "home_position"
    GPS_GLOBAL_ORIGIN = "gps_global_origin"


class GeoError(ValueError):
    """A geographic point or section is invalid: ``key`` (dotted path) and ``message``."""

    def __init__(self, key: str, message: str) -> None:
        self.key, self.message = key, message
        super().__init__(f"{key}: {message}")


class OriginSection(StrictModel):
    """[origin]: explicit ``lat``/``lon`` (deg) and ``alt`` (m AMSL), or ``source``."""

    source: OriginSource = OriginSource.EXPLICIT
    lat: float | None = None
    lon: float | None = None
    alt: float | None = None

    @model_validator(mode="after")
    def _form(self) -> OriginSection:
        given = [v is not None for v in (self.lat, self.lon, self.alt)]
        if self.source == OriginSource.EXPLICIT:
            if not all(given):
                raise ValueError("give lat, lon (degrees) and alt (m AMSL), or source = "
                                 "'home_position' / 'gps_global_origin'")
            check_lat_lon(float(self.lat), float(self.lon))  # type: ignore[arg-type]
            if not math.isfinite(float(self.alt)):  # type: ignore[arg-type]
                raise ValueError(f"alt must be a finite altitude (m AMSL), got {self.alt}")
        elif any(given):
            raise ValueError(f"source '{self.source}' is read from the vehicle: give no "
                             "lat/lon/alt with it")
        return self

    def point(self) -> GeoPoint | None:
        """The explicit origin, or None when it comes from the vehicle."""
        if self.source != OriginSource.EXPLICIT:
            return None
        return GeoPoint(float(self.lat), float(self.lon), float(self.alt))  # type: ignore[arg-type]


class FenceSection(StrictModel):
    """[[fences]] after localisation: ``kind``, a ``polygon`` ([x, y] ENU m, >= 3 vertices,
    not self-intersecting) or a circle ``center`` [x, y] + ``radius`` (m)."""

    name: str = ""
    kind: FenceKind
    polygon: list[Vec2] | None = None
    center: Vec2 | None = None
    radius: PosFloat | None = None

    @model_validator(mode="after")
    def _one_shape(self) -> FenceSection:
        if (self.polygon is None) == (self.center is None):
            raise ValueError("give a polygon = [[x, y], ...] or a center = [x, y] with a radius")
        if self.center is not None and self.radius is None:
            raise ValueError("a circle needs radius (m)")
        if self.polygon is not None:
            if self.radius is not None:
                raise ValueError("a polygon takes no radius")
            if len(self.polygon) < 3:
                raise ValueError(f"a polygon needs >= 3 vertices, got {len(self.polygon)}")
            poly = np.asarray(self.polygon, dtype=float)
            if not np.all(np.isfinite(poly)):
                raise ValueError("polygon vertices must be finite")
            bad = self_intersection(poly)
            if bad is not None:
                i, j = bad
                raise ValueError(f"the polygon intersects itself (edge {i} -> {i + 1} and "
                                 f"edge {j} -> {(j + 1) % len(poly)})")
        return self

    def to_fence(self, index: int) -> Fence:
        name = self.name or f"fence{index}"
        if self.polygon is not None:
            return Fence(self.kind, name, polygon=np.asarray(self.polygon, dtype=float))
        return Fence(self.kind, name, center=np.asarray(self.center, dtype=float),
                     radius=float(self.radius))  # type: ignore[arg-type]


class RallySection(StrictModel):
    """[[rally]]: a rally point ``point`` [x, y, z] ENU m (or geographic), optional name."""

    name: str = ""
    point: Annotated[list[float], Field(min_length=3, max_length=3)]


# --------------------------------------------------------------------------- localisation

#: (section, key) pairs holding one position (3-D unless listed in _TWO_D).
_POINT_KEYS = [("trajectory", "position"), ("trajectory", "start"), ("trajectory", "end"),
               ("trajectory", "center"), ("plan", "land_at")]
_TWO_D = {("plan", "land_at")}


def _is_geo(v: Any) -> bool:
    return isinstance(v, dict) and ("lat" in v or "lon" in v)


def _to_local(v: dict[str, Any], key: str, origin: GeoPoint | None, dims: int,
              source: OriginSource | None) -> list[float]:
    """One geographic table -> [x, y(, z)] ENU m (module docstring), or GeoError."""
    if origin is None:
        why = (f"the origin is the vehicle's {source} (read at connect): resolve it first "
               "(gcs check --origin LAT,LON,ALT)" if source is not None and
               source != OriginSource.EXPLICIT else "a geographic point needs an [origin]")
        raise GeoError(key, why)
    allowed = {"lat", "lon"} | ({"alt", "amsl"} if dims == 3 else set())
    extra = set(v) - allowed
    if extra:
        raise GeoError(key, f"unknown key(s) {sorted(extra)} in a geographic point "
                            f"(allowed: {sorted(allowed)})")
    try:
        lat, lon = float(v["lat"]), float(v["lon"])
        check_lat_lon(lat, lon)
    except KeyError as exc:
        raise GeoError(key, f"a geographic point needs {exc.args[0]}") from None
    except (TypeError, ValueError) as exc:
        raise GeoError(key, str(exc)) from None
    dist = great_circle_m(origin.lat, origin.lon, lat, lon)
    if dist > MAX_ORIGIN_DISTANCE_M:
        raise GeoError(key, f"({lat}, {lon}) is {dist / 1000:.1f} km from the origin "
                            f"({origin.lat}, {origin.lon}); at most "
                            f"{MAX_ORIGIN_DISTANCE_M / 1000:g} km")
    if dims == 2:
        return [float(c) for c in geo_to_enu(origin, lat, lon, origin.alt)[:2]]
    if ("alt" in v) == ("amsl" in v):
        raise GeoError(key, "give exactly one of alt (m above the origin) or amsl (m AMSL)")
    try:
        h = float(v["alt"]) + origin.alt if "alt" in v else float(v["amsl"])
    except (TypeError, ValueError):
        raise GeoError(key, "alt/amsl must be a number of metres") from None
    if not math.isfinite(h):
        raise GeoError(key, "alt/amsl must be a finite number of metres")
    return [float(c) for c in geo_to_enu(origin, lat, lon, h)]


def localize(data: dict[str, Any], origin: GeoPoint | None = None
             ) -> tuple[dict[str, Any], GeoPoint | None, OriginSource | None]:
    """Every geographic point of the parsed TOML ``data`` replaced by ENU metres from the
    origin: the explicit ``[origin]``, else ``origin`` (the vehicle's, resolved by the
    caller). Returns (new data, the origin used or None, the origin's source or None without
    an ``[origin]``). Raises :class:`GeoError` (key path + reason) or pydantic's
    ValidationError for a malformed ``[origin]``."""
    out = dict(data)
    source: OriginSource | None = None
    if "origin" in data:
        sec = OriginSection.model_validate(data["origin"])
        source = sec.source
        origin = sec.point() or origin
    else:
        origin = None
    for sect, k in _POINT_KEYS:
        d = out.get(sect)
        if isinstance(d, dict) and _is_geo(d.get(k)):
            out[sect] = d = dict(d)
            d[k] = _to_local(d[k], f"{sect}.{k}", origin, 2 if (sect, k) in _TWO_D else 3, source)
    traj = out.get("trajectory")
    if isinstance(traj, dict):
        traj = out["trajectory"] = dict(traj)
        if isinstance(traj.get("points"), list):
            traj["points"] = [_to_local(p, f"trajectory.points[{i}]", origin, 3, source)
                              if _is_geo(p) else p for i, p in enumerate(traj["points"])]
        yaw = traj.get("yaw")
        if isinstance(yaw, dict) and _is_geo(yaw.get("point")):
            traj["yaw"] = dict(yaw, point=_to_local(yaw["point"], "trajectory.yaw.point",
                                                    origin, 3, source))
    out["obstacles"] = _list_points(out.get("obstacles"), "obstacles", "center", origin, 3, source)
    out["rally"] = _list_points(out.get("rally"), "rally", "point", origin, 3, source)
    fences = out.get("fences")
    if isinstance(fences, list):
        new = []
        for i, f in enumerate(fences):
            if isinstance(f, dict):
                f = dict(f)
                if _is_geo(f.get("center")):
                    f["center"] = _to_local(f["center"], f"fences[{i}].center", origin, 2, source)
                if isinstance(f.get("polygon"), list):
                    f["polygon"] = [_to_local(p, f"fences[{i}].polygon[{j}]", origin, 2, source)
                                    if _is_geo(p) else p for j, p in enumerate(f["polygon"])]
            new.append(f)
        out["fences"] = new
    for k in ("obstacles", "rally", "fences"):
        if out.get(k) is None:
            out.pop(k, None)
    return out, origin, source


def _list_points(items: Any, name: str, key: str, origin: GeoPoint | None, dims: int,
                 source: OriginSource | None) -> Any:
    if not isinstance(items, list):
        return items
    out = []
    for i, it in enumerate(items):
        if isinstance(it, dict) and _is_geo(it.get(key)):
            it = dict(it, **{key: _to_local(it[key], f"{name}[{i}].{key}", origin, dims, source)})
        out.append(it)
    return out
