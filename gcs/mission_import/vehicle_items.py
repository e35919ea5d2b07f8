"""The vehicle's own mission items <-> the station's geographic mission.

**Pulled** (:func:`to_imported`): the MISSION list goes through the same item table and
refusals as a planner file (:func:`gcs.mission_import.items.interpret`; "item N" is the
vehicle's sequence number), the FENCE list's polygon-vertex runs
(MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION/EXCLUSION, the run's vertex count in param1) and
circles (MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION/EXCLUSION, radius m in param1) become
``[[fences]]``, the RALLY list's MAV_CMD_NAV_RALLY_POINTs ``[[rally]]``. The origin is the
vehicle's home, so relative altitudes (frames 3, 6) are metres above the origin. On ArduPilot
mission item 0 is home and is not flown. A fence return point (MAV_CMD_NAV_FENCE_RETURN_POINT)
is left out with a warning: the station holds at a fence, it does not fly there.

**Pushed** (:func:`to_items`): a loaded mission's QGroundControl form
(:func:`gcs.mission_import.export.to_plan`: take-off, speed changes, waypoints, landing,
fences, rally points) as wire items, altitudes relative to the vehicle's home (frame 3; a
mission whose origin is not at home's altitude is shifted by the difference), fence points in
frame 0; on ArduPilot home is prepended as item 0.
"""

from __future__ import annotations

import math

from controller.fences import FenceKind
from controller.geodetic import GeoPoint
from gcs.link.mission_protocol import MissionItem, MissionType
from gcs.mission import Mission
from gcs.mission_import.export import to_plan
from gcs.mission_import.formats import _polygon_ok
from gcs.mission_import.items import (
    FRAMES_AMSL,
    GeoPlace,
    Imported,
    ImportRefused,
    RawItem,
    check_place,
    interpret,
)

FENCE_RETURN, VERTEX_INC, VERTEX_EXC, CIRCLE_INC, CIRCLE_EXC = 5000, 5001, 5002, 5003, 5004
RALLY_POINT = 5100
NAV_WAYPOINT = 16
FRAME_GLOBAL, FRAME_MISSION, FRAME_REL = 0, 2, 3


def _f32(v: float) -> float:
    """A float32 wire value as the decimal it was written from (0.6, not 0.6000000238)."""
    return float(f"{v:.7g}") if math.isfinite(v) else v


def to_imported(source: str, lists: dict[MissionType, list[MissionItem]], home: GeoPoint,
                home_is_item_zero: bool, cruise_speed: float,
                skip_unsupported: bool = False) -> Imported:
    """The vehicle's three lists -> :class:`Imported` with origin ``home`` (module
    docstring). Raises :class:`ImportRefused` naming ``source`` and the item."""
    mission = lists.get(MissionType.MISSION, [])
    start = 1 if home_is_item_zero and mission else 0
    raw = []
    for seq in range(start, len(mission)):
        it = mission[seq]
        lat, lon = (0.0, 0.0) if it.frame == FRAME_MISSION else (it.lat, it.lon)
        params = (_f32(it.params[0]), _f32(it.params[1]), _f32(it.params[2]),
                  _f32(it.params[3]))
        raw.append(RawItem(seq, it.command, it.frame, params, lat, lon, _f32(it.z)))
    imp = interpret(source, raw, home, cruise_speed, skip_unsupported)
    imp.fences = _fences(source, lists.get(MissionType.FENCE, []), home, imp.warnings)
    imp.rally = _rally(source, lists.get(MissionType.RALLY, []), home)
    return imp


def _fences(source: str, items: list[MissionItem], o: GeoPoint, warnings: list[str]) -> list[dict]:
    out: list[dict] = []
    i = 0
    while i < len(items):
        it, where = items[i], f"fence item {i}"
        if it.command in (VERTEX_INC, VERTEX_EXC):
            n = int(round(it.params[0])) if math.isfinite(it.params[0]) else 0
            run = items[i:i + n]
            if n < 3 or len(run) < n or any(
                    r.command != it.command or int(round(r.params[0])) != n for r in run):
                raise ImportRefused(source, where, f"a polygon of {n} vertices (param1) needs "
                                    f"{max(n, 3)} consecutive vertex items of one kind")
            verts = [(r.lat, r.lon) for r in run]
            _polygon_ok(source, where, verts, o)
            kind = FenceKind.INCLUSION if it.command == VERTEX_INC else FenceKind.EXCLUSION
            out.append({"kind": str(kind), "polygon": verts})
            i += n
            continue
        if it.command in (CIRCLE_INC, CIRCLE_EXC):
            check_place(source, where, it.lat, it.lon, o)
            r = _f32(it.params[0])
            if not (math.isfinite(r) and r > 0):
                raise ImportRefused(source, where, f"circle radius (param1) must be > 0 m, "
                                    f"got {r}")
            kind = FenceKind.INCLUSION if it.command == CIRCLE_INC else FenceKind.EXCLUSION
            out.append({"kind": str(kind), "center": (it.lat, it.lon), "radius": float(r)})
        elif it.command == FENCE_RETURN:
            warnings.append(f"{source}: {where}: fence return point left out (the station "
                            "holds at a fence)")
        else:
            raise ImportRefused(source, where, f"command {it.command} is not a fence item")
        i += 1
    return out


def _rally(source: str, items: list[MissionItem], o: GeoPoint) -> list[GeoPlace]:
    out = []
    for i, it in enumerate(items):
        where = f"rally item {i}"
        if it.command != RALLY_POINT:
            raise ImportRefused(source, where, f"command {it.command} is not a rally point")
        check_place(source, where, it.lat, it.lon, o)
        if not math.isfinite(it.z):
            raise ImportRefused(source, where, f"altitude is not a number ({it.z})")
        out.append(GeoPlace(it.lat, it.lon, _f32(it.z), amsl=it.frame in FRAMES_AMSL))
    return out


def _e7(deg: float) -> int:
    return int(round(deg * 1e7))


def to_items(m: Mission, origin: GeoPoint, home: GeoPoint,
             home_is_item_zero: bool) -> dict[MissionType, list[MissionItem]]:
    """A loaded mission (placed with ``origin``) as the vehicle's three lists (module
    docstring). Raises ExportRefused for a trajectory type with no waypoint form."""
    doc = to_plan(m, origin)
    dz = origin.alt - home.alt  # m above the origin -> m above home
    mission: list[MissionItem] = []
    if home_is_item_zero:
        mission.append(MissionItem(NAV_WAYPOINT, FRAME_GLOBAL, (0.0, 0.0, 0.0, 0.0),
                                   _e7(home.lat), _e7(home.lon), home.alt))
    for it in doc["mission"]["items"]:
        p = [math.nan if v is None else float(v) for v in it["params"]]
        params = (p[0] if math.isfinite(p[0]) else 0.0, p[1] if math.isfinite(p[1]) else 0.0,
                  p[2] if math.isfinite(p[2]) else 0.0, p[3])
        if it["frame"] == FRAME_MISSION:
            mission.append(MissionItem(it["command"], FRAME_MISSION, params, int(p[4]),
                                       int(p[5]), p[6]))
        else:
            mission.append(MissionItem(it["command"], FRAME_REL, params, _e7(p[4]), _e7(p[5]),
                                       p[6] + dz))
    fence: list[MissionItem] = []
    for poly in doc["geoFence"]["polygons"]:
        cmd = VERTEX_INC if poly["inclusion"] else VERTEX_EXC
        n = float(len(poly["polygon"]))
        fence += [MissionItem(cmd, FRAME_GLOBAL, (n, 0.0, 0.0, 0.0), _e7(lat), _e7(lon), 0.0)
                  for lat, lon in poly["polygon"]]
    for c in doc["geoFence"]["circles"]:
        cmd = CIRCLE_INC if c["inclusion"] else CIRCLE_EXC
        lat, lon = c["circle"]["center"]
        fence.append(MissionItem(cmd, FRAME_GLOBAL, (float(c["circle"]["radius"]), 0.0, 0.0, 0.0),
                                 _e7(lat), _e7(lon), 0.0))
    rally = [MissionItem(RALLY_POINT, FRAME_REL, (0.0, 0.0, 0.0, 0.0), _e7(lat), _e7(lon),
                         alt + dz)
             for lat, lon, alt in doc["rallyPoints"]["points"]]
    return {MissionType.MISSION: mission, MissionType.FENCE: fence, MissionType.RALLY: rally}
