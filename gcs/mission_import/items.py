"""Mission items (QGC ``.plan`` and WPL ``.waypoints`` alike) -> the station's mission TOML.

A planner's mission is a list of MAVLink mission items. This module turns the ones the
station can fly into a ``route`` trajectory (``controller.legs``: straight rest-to-rest legs,
a hold at any waypoint) with geographic points, and refuses the rest with the item number
and why (or skips each with a warning under ``skip_unsupported``):

=====================  ============================================================
NAV_TAKEOFF (22)       ``[vehicle] takeoff_altitude`` (its altitude above home); its
                       position is not used: the station climbs above home
NAV_WAYPOINT (16)      a route point; param1 hold (s), param2 acceptance radius (m)
NAV_LOITER_TIME (19)   a route point held param1 s (lat/lon 0: the previous point)
NAV_LAND (21)          the end: land at its lat/lon (``plan.land_at``), or straight down
                       when it is the last waypoint's place (or lat/lon 0)
NAV_RETURN_TO_LAUNCH   the end: land at home (``plan.land_at = [0, 0]``)
DO_CHANGE_SPEED (178)  param2 (m/s, > 0) is the speed of the legs that follow
=====================  ============================================================

Frames: MAV_FRAME_GLOBAL(_INT) (0, 5): altitude AMSL, written ``{lat, lon, amsl}``;
MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT) (3, 6): above home, written ``{lat, lon, alt}`` (home is
the mission's origin); MAV_FRAME_MISSION (2) for DO items. Terrain frames (10, 11) are
refused: the station has no terrain model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from controller.geodetic import GeoPoint, great_circle_m
from gcs.mission_geo import MAX_ORIGIN_DISTANCE_M

NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF = 16, 19, 20, 21, 22
DO_CHANGE_SPEED = 178
SUPPORTED = {NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF, DO_CHANGE_SPEED}
FRAMES_AMSL, FRAMES_RELATIVE, FRAME_MISSION, FRAMES_TERRAIN = {0, 5}, {3, 6}, 2, {10, 11}
#: Metres below which a LAND's place counts as the last waypoint's.
SAME_PLACE_M = 0.01


class ImportRefused(ValueError):
    """A planner file cannot be flown: ``str()`` is ``FILE: item N: reason`` (one line)."""

    def __init__(self, path: str, where: str, reason: str) -> None:
        self.path, self.where, self.reason = path, where, reason
        super().__init__(f"{path}: {where}: {reason}" if where else f"{path}: {reason}")


@dataclass(frozen=True)
class RawItem:
    """One mission item as the file gives it: ``number`` (1-based, as planners show it),
    MAV_CMD ``command``, MAV_FRAME ``frame``, ``params`` p1..p4 (NaN: unused) and
    ``lat``/``lon`` (deg), ``alt`` (m, per the frame)."""

    number: int
    command: int
    frame: int
    params: tuple[float, float, float, float]
    lat: float
    lon: float
    alt: float


@dataclass
class GeoPlace:
    """A geographic point of the output: lat, lon (deg) and alt (m above home) or AMSL."""

    lat: float
    lon: float
    alt: float
    amsl: bool = False

    def table(self) -> dict[str, float]:
        return {"lat": self.lat, "lon": self.lon, ("amsl" if self.amsl else "alt"): self.alt}


@dataclass
class Imported:
    """What a planner file says, in the station's terms (see the module docstring)."""

    origin: GeoPoint
    takeoff_altitude: float | None = None
    points: list[GeoPlace] = field(default_factory=list)
    holds: list[float] = field(default_factory=list)
    acceptance: list[float] = field(default_factory=list)
    speeds: list[float] = field(default_factory=list)  # per leg from the take-off point
    end: str = "none"  # "none" | "land" | "rtl"
    land_at: tuple[float, float] | None = None  # lat, lon
    fences: list[dict] = field(default_factory=list)  # {kind, polygon | center+radius} (deg)
    rally: list[GeoPlace] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def command_name(cmd: int) -> str:
    """MAV_CMD_NAV_WAYPOINT -> 'NAV_WAYPOINT' (pymavlink's table), else 'command N'."""
    # lazy: pymavlink's dialect (~0.1 s) only to name a command in a message; `gcs import` of
    # a plan the station flies loads none
    from pymavlink.dialects.v20 import common

    e = common.enums["MAV_CMD"].get(cmd)
    return e.name.removeprefix("MAV_CMD_") if e is not None else f"command {cmd}"


def check_place(path: str, where: str, lat: float, lon: float, origin: GeoPoint) -> None:
    """Refuse a non-finite or out-of-range lat/lon, or one too far from the origin."""
    for name, v, lim in (("latitude", lat, 90.0), ("longitude", lon, 180.0)):
        if not math.isfinite(v):
            raise ImportRefused(path, where, f"{name} is not a number ({v})")
        if abs(v) > lim:
            raise ImportRefused(path, where, f"{name} {v} is outside -{lim:g}..{lim:g} degrees")
    d = great_circle_m(origin.lat, origin.lon, lat, lon)
    if d > MAX_ORIGIN_DISTANCE_M:
        raise ImportRefused(path, where, f"({lat}, {lon}) is {d / 1000:.1f} km from the origin "
                            f"({origin.lat}, {origin.lon}); at most "
                            f"{MAX_ORIGIN_DISTANCE_M / 1000:g} km")


def _num(path: str, it: RawItem, v: float, what: str, minimum: float = 0.0) -> float:
    if not math.isfinite(v) or v < minimum:
        raise ImportRefused(path, f"item {it.number}", f"{command_name(it.command)} {what} must "
                            f"be a finite number >= {minimum:g}, got {v}")
    return float(v)


def _place(path: str, it: RawItem, origin: GeoPoint) -> GeoPlace:
    where = f"item {it.number}"
    check_place(path, where, it.lat, it.lon, origin)
    if not math.isfinite(it.alt):
        raise ImportRefused(path, where, f"altitude is not a number ({it.alt})")
    return GeoPlace(it.lat, it.lon, float(it.alt), amsl=it.frame in FRAMES_AMSL)


def _unsupported(path: str, it: RawItem) -> str | None:
    """Why the station cannot fly ``it`` (None: it can)."""
    if it.command not in SUPPORTED:
        from pymavlink.dialects.v20 import common  # lazy: as in command_name

        if it.command not in common.enums["MAV_CMD"]:
            return f"unknown command {it.command}"
        return f"{command_name(it.command)} ({it.command}) is not something the station flies"
    if it.frame in FRAMES_TERRAIN:
        return f"{command_name(it.command)} in a terrain frame ({it.frame}): the station has " \
               "no terrain model"
    positional = it.command not in (DO_CHANGE_SPEED, NAV_RTL)
    if positional and it.frame not in FRAMES_AMSL | FRAMES_RELATIVE:
        return f"{command_name(it.command)} in frame {it.frame}: only global frames (0, 3, 5, 6)"
    return None


def interpret(path: str, items: list[RawItem], origin: GeoPoint, cruise_speed: float,
              skip_unsupported: bool = False) -> Imported:
    """The items of a planner mission -> :class:`Imported` (module docstring). Raises
    :class:`ImportRefused` naming the item; with ``skip_unsupported`` an unsupported item is
    left out with a warning instead."""
    out = Imported(origin)
    speed = _num(path, RawItem(0, DO_CHANGE_SPEED, 2, (0, 0, 0, 0), 0, 0, 0), cruise_speed,
                 "cruise speed", 1e-6)
    for it in items:
        why = _unsupported(path, it)
        if why is not None:
            if not skip_unsupported:
                raise ImportRefused(path, f"item {it.number}", why + " (--skip-unsupported "
                                    "leaves such items out)")
            out.warnings.append(f"{path}: item {it.number}: skipped: {why}")
            continue
        if out.end != "none":
            raise ImportRefused(path, f"item {it.number}", f"{command_name(it.command)} after "
                                "the landing: nothing is flown after NAV_LAND/RTL")
        if it.command == NAV_TAKEOFF:
            alt = it.alt - origin.alt if it.frame in FRAMES_AMSL else it.alt
            out.takeoff_altitude = _num(path, it, alt, "altitude above home", 0.1)
        elif it.command == DO_CHANGE_SPEED:
            if math.isfinite(it.params[1]) and it.params[1] > 0:
                speed = float(it.params[1])
            elif not (math.isfinite(it.params[1]) and it.params[1] == -1):
                raise ImportRefused(path, f"item {it.number}", "DO_CHANGE_SPEED speed (param2) "
                                    f"must be > 0 m/s or -1 (no change), got {it.params[1]}")
        elif it.command in (NAV_WAYPOINT, NAV_LOITER_TIME):
            _add_point(path, it, out, origin, speed)
        elif it.command == NAV_RTL:
            out.end = "rtl"
        else:  # NAV_LAND
            out.end = "land"
            if not (it.lat == 0 and it.lon == 0):
                check_place(path, f"item {it.number}", it.lat, it.lon, origin)
                last = out.points[-1] if out.points else None
                if last is None or great_circle_m(last.lat, last.lon, it.lat, it.lon) > \
                        SAME_PLACE_M:
                    out.land_at = (float(it.lat), float(it.lon))
    if not out.points:
        raise ImportRefused(path, "", "no waypoint to fly (NAV_WAYPOINT / NAV_LOITER_TIME)")
    return out


def _add_point(path: str, it: RawItem, out: Imported, origin: GeoPoint, speed: float) -> None:
    hold = _num(path, it, it.params[0] if math.isfinite(it.params[0]) else 0.0, "hold time (s)")
    acc = 0.0
    if it.command == NAV_WAYPOINT and math.isfinite(it.params[1]):
        acc = _num(path, it, it.params[1], "acceptance radius (m)")
    if it.command == NAV_LOITER_TIME and it.lat == 0 and it.lon == 0:
        if not out.points:
            raise ImportRefused(path, f"item {it.number}", "NAV_LOITER_TIME at the current "
                                "position (lat/lon 0) before any waypoint")
        out.holds[-1] += hold
        return
    p = _place(path, it, origin)
    if out.points and great_circle_m(out.points[-1].lat, out.points[-1].lon, p.lat, p.lon) \
            <= SAME_PLACE_M and out.points[-1].alt == p.alt and out.points[-1].amsl == p.amsl:
        out.holds[-1] += hold  # the same place again: one longer hold
        return
    out.points.append(p)
    out.holds.append(hold)
    out.acceptance.append(acc)
    out.speeds.append(speed)
