"""What does not move in a flight, as JSON for the web page: a mission's reference path,
obstacles (centre, physical radius, r_s), geofences (the ``[[fences]]`` polygons and circles,
and the safety box ``geofence_min``/``geofence_max``), u_max and geographic origin.

Frame: ENU metres in the page's frame. A single vehicle's page frame is its home; a fleet's
is the fleet's shared frame, so every position of a vehicle is shifted by its ``home``. Pure
functions of a :class:`gcs.mission.Mission`; no I/O.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gcs.mission import Mission

#: Points of the sampled reference path (enough for a smooth curve, small on the wire).
REFERENCE_POINTS = 300


def _r(v: float, nd: int = 3) -> float:
    return round(float(v), nd)


def reference_path(mission: Mission, home: np.ndarray, n: int = REFERENCE_POINTS) -> list:
    """[[x, y, z], ...] of the reference over its tracking time, page frame (m)."""
    dur = max(float(mission.plan.track_duration_s), 1e-3)
    out = []
    for t in np.linspace(0.0, dur, n):
        p = np.asarray(mission.reference.sample(float(t)).eta[:3], dtype=float) + home
        out.append([_r(p[0]), _r(p[1]), _r(p[2])])
    return out


def obstacles(mission: Mission, home: np.ndarray) -> list[dict[str, Any]]:
    """Each obstacle: name, shape, centre [x, y, z] (page frame), radius and r_s (m)."""
    out = []
    for i, ob in enumerate(mission.obstacles):
        c = np.asarray(ob.center, dtype=float) + home
        out.append(
            {
                "name": ob.name or f"obstacle{i}",
                "shape": ob.shape,
                "center": [_r(c[0]), _r(c[1]), _r(c[2])],
                "radius": _r(ob.radius),
                "r_s": _r(ob.safety_radius),
            }
        )
    return out


def fences(mission: Mission, home: np.ndarray) -> list[dict[str, Any]]:
    """Each fence: name, kind (inclusion|exclusion) and a ``polygon`` [[x, y], ...] or a
    ``center`` [x, y] with ``radius``; plus the safety box as a ``box`` inclusion fence."""
    h = np.asarray(home, dtype=float)[:2]
    out: list[dict[str, Any]] = []
    lo = np.asarray(mission.safety.geofence_min, dtype=float)[:2] + h
    hi = np.asarray(mission.safety.geofence_max, dtype=float)[:2] + h
    out.append(
        {
            "name": "geofence box",
            "kind": "box",
            "polygon": [
                [_r(lo[0]), _r(lo[1])],
                [_r(hi[0]), _r(lo[1])],
                [_r(hi[0]), _r(hi[1])],
                [_r(lo[0]), _r(hi[1])],
            ],
        }
    )
    for f in getattr(mission.safety, "fences", ()) or ():
        item: dict[str, Any] = {"name": f.name, "kind": str(f.kind)}
        if f.polygon is not None:
            item["polygon"] = [[_r(p[0] + h[0]), _r(p[1] + h[1])] for p in f.polygon]
        else:
            item["center"] = [_r(f.center[0] + h[0]), _r(f.center[1] + h[1])]
            item["radius"] = _r(f.radius)
        out.append(item)
    return out


def vehicle_scene(name: str, mission: Mission, home: Any = None) -> dict[str, Any]:
    """The static part of one vehicle's view (see the module docstring)."""
    h = np.zeros(3) if home is None else np.asarray(home, dtype=float)
    origin = mission.origin
    return {
        "name": name,
        "mission": mission.name,
        "home": [_r(h[0]), _r(h[1]), _r(h[2])],
        "reference": reference_path(mission, h),
        "obstacles": obstacles(mission, h),
        "fences": fences(mission, h),
        "u_max": [_r(u) for u in np.asarray(mission.vehicle.model.u_max, dtype=float)],
        "origin": None
        if origin is None
        else {"lat": float(origin.lat), "lon": float(origin.lon), "alt": float(origin.alt)},
        "track_duration_s": _r(mission.plan.track_duration_s),
    }
