"""A loaded mission -> a QGroundControl ``.plan`` (JSON), so QGC shows what the station flies.

Geographic positions come from the mission's local ENU metres through the mission's origin
(``controller.geodetic``, PX4's projection; a local-ENU mission needs an explicit origin).
Items: NAV_TAKEOFF to ``takeoff_altitude`` above home; a DO_CHANGE_SPEED wherever the leg
speed changes; a NAV_WAYPOINT per point (param1 hold s, param2 acceptance radius m, frame
GLOBAL_RELATIVE_ALT: altitude = local z); then NAV_RETURN_TO_LAUNCH when the mission lands at
home (``land_at = [0, 0]``), NAV_LAND at ``land_at`` or at the last point, or nothing when it
does not land. The route's first point is left out when it is the take-off point. Fences:
``geoFence`` polygons and circles; rally points: ``rallyPoints``. Trajectory types with
waypoints (route, waypoints, line, hover) are exported; the others are refused
(:class:`ExportRefused`).
"""

from __future__ import annotations

import math
import tomllib

import numpy as np

from controller.fences import FenceKind
from controller.geodetic import GeoPoint, enu_to_geo
from gcs.mission import Mission
from gcs.mission_import.items import (
    DO_CHANGE_SPEED,
    NAV_LAND,
    NAV_RTL,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
)

FRAME_REL, FRAME_MISSION = 3, 2


class ExportRefused(ValueError):
    """The mission has no .plan form (one line: why)."""


def _route(m: Mission) -> tuple[np.ndarray, list[float], list[float], list[float]]:
    """(points (n, 3) ENU m, per-leg speeds, per-point holds, per-point acceptance radii)."""
    path = m.reference.path  # type: ignore[attr-defined]
    kind = m.trajectory_type
    if kind == "route":
        n = len(path.points)
        return (path.points, [float(s) for s in path.speeds], [float(h) for h in path.holds],
                list(_acceptance(m, n)))
    if kind == "waypoints":
        pts = np.asarray(path.points)
        n = len(pts)
        return pts, [float(path.max_speed)] * (n - 1), [0.0] * n, [0.0] * n
    if kind == "line":
        v = np.linalg.norm(path.delta) * 35.0 / 16.0 / float(path.duration)
        return np.stack([path.start, path.end]), [float(v)], [0.0, 0.0], [0.0, 0.0]
    if kind == "hover":
        return (np.asarray([path.position]), [], [float(m.plan.track_duration_s)], [0.0])
    raise ExportRefused(f"trajectory type '{kind}' has no waypoint form: export supports "
                        "route, waypoints, line and hover")


def _acceptance(m: Mission, n: int) -> list[float]:
    try:
        acc = tomllib.loads(m.text)["trajectory"].get("acceptance_radius")
    except (tomllib.TOMLDecodeError, KeyError):
        acc = None
    return [float(a) for a in acc] if acc else [0.0] * n


def _item(seq: int, cmd: int, frame: int, params: list[float]) -> dict:
    return {"type": "SimpleItem", "autoContinue": True, "command": cmd, "doJumpId": seq,
            "frame": frame, "params": [None if isinstance(v, float) and math.isnan(v) else v
                                       for v in params]}


def to_plan(m: Mission, origin: GeoPoint | None = None) -> dict:
    """The ``.plan`` document of ``m`` (module docstring); ``origin`` for a local mission."""
    o = m.origin or origin
    if o is None:
        raise ExportRefused("a local-ENU mission needs --origin LAT,LON,ALT to be placed on the "
                            "map")
    pts, speeds, holds, acc = _route(m)
    alt0 = float(m.vehicle.takeoff_altitude)
    items: list[dict] = []
    nan = math.nan
    items.append(_item(1, NAV_TAKEOFF, FRAME_REL, [0.0, 0.0, 0.0, nan, o.lat, o.lon, alt0]))
    start = 1 if np.allclose(pts[0], [0.0, 0.0, alt0], atol=1e-6) and len(pts) > 1 else 0
    cruise = speeds[0] if speeds else 1.0
    current = cruise
    for i in range(start, len(pts)):
        if i > 0 and abs(speeds[i - 1] - current) > 1e-9:
            current = speeds[i - 1]
            items.append(_item(len(items) + 1, DO_CHANGE_SPEED, FRAME_MISSION,
                               [1.0, current, -1.0, 0.0, 0.0, 0.0, 0.0]))
        lat, lon, _ = enu_to_geo(o, pts[i])
        items.append(_item(len(items) + 1, NAV_WAYPOINT, FRAME_REL,
                           [holds[i], acc[i], 0.0, nan, float(lat), float(lon), float(pts[i][2])]))
    if m.plan.land:
        if m.plan.land_at is not None and np.allclose(m.plan.land_at, 0.0, atol=1e-6):
            items.append(_item(len(items) + 1, NAV_RTL, FRAME_MISSION, [0.0] * 7))
        else:
            xy = m.plan.land_at if m.plan.land_at is not None else pts[-1][:2]
            lat, lon, _ = enu_to_geo(o, np.array([xy[0], xy[1], 0.0]))
            items.append(_item(len(items) + 1, NAV_LAND, FRAME_REL,
                               [0.0, 0.0, 0.0, nan, float(lat), float(lon), 0.0]))
    return {
        "fileType": "Plan", "groundStation": "nmpc-gcs", "version": 1,
        "mission": {"version": 2, "firmwareType": 12, "vehicleType": 2,
                    "cruiseSpeed": cruise, "hoverSpeed": cruise,
                    "plannedHomePosition": [o.lat, o.lon, o.alt], "items": items},
        "geoFence": _fences(m, o),
        "rallyPoints": {"version": 2, "points": [
            [float(v) for v in enu_to_geo(o, np.asarray(r))[:2]] + [float(r[2])]
            for r in m.rally]},
    }


def _fences(m: Mission, o: GeoPoint) -> dict:
    polygons, circles = [], []
    for f in m.safety.fences:
        inc = f.kind == FenceKind.INCLUSION
        if f.polygon is not None:
            verts = [[float(v) for v in enu_to_geo(o, np.array([x, y, 0.0]))[:2]]
                     for x, y in f.polygon]
            polygons.append({"inclusion": inc, "polygon": verts, "version": 1})
        else:
            c = enu_to_geo(o, np.array([f.center[0], f.center[1], 0.0]))
            circles.append({"inclusion": inc, "version": 1, "circle": {
                "center": [float(c[0]), float(c[1])], "radius": float(f.radius)}})
    return {"version": 2, "polygons": polygons, "circles": circles}
