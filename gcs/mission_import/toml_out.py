"""An :class:`~gcs.mission_import.items.Imported` mission -> mission TOML text (geographic).

The route starts at the take-off point (``[0, 0, takeoff_altitude]``, local: where the
station's climb ends) and goes through every waypoint in ``{lat, lon, alt|amsl}`` form; the
geofence box (``[safety] geofence_min/max``) is set to contain everything with
:data:`BOX_MARGIN_M` to spare (the file's inclusion fence, if any, is the real limit) and
``max_altitude`` to :data:`CEILING_ABOVE_M` above the highest point (at least the default).
"""

from __future__ import annotations

import numpy as np
import tomli_w

from controller.geodetic import geo_to_enu
from gcs.mission_import.items import GeoPlace, Imported

DEFAULT_TAKEOFF_M = 1.5
BOX_MARGIN_M = 10.0
CEILING_ABOVE_M = 5.0
DEFAULT_CEILING_M = 10.0


def _local(imp: Imported, p: GeoPlace) -> np.ndarray:
    o = imp.origin
    return geo_to_enu(o, p.lat, p.lon, p.alt if p.amsl else p.alt + o.alt)


def cap_speeds(imp: Imported, max_speed: float) -> None:
    """Lower every leg speed above ``max_speed`` (m/s) to it, one warning for all of them."""
    capped = [i for i, s in enumerate(imp.speeds) if s > max_speed]
    if capped:
        top = max(imp.speeds)
        imp.speeds = [min(s, max_speed) for s in imp.speeds]
        imp.warnings.append(f"{len(capped)} leg(s) faster than --max-speed {max_speed:g} m/s "
                            f"(up to {top:g} m/s) fly at {max_speed:g} m/s")


def to_document(imp: Imported, name: str) -> dict:
    """The mission as a TOML-ready dict (module docstring)."""
    o = imp.origin
    alt0 = imp.takeoff_altitude if imp.takeoff_altitude is not None else DEFAULT_TAKEOFF_M
    traj = {
        "type": "route",
        "points": [[0.0, 0.0, float(alt0)]] + [p.table() for p in imp.points],
        "max_speed": float(max(imp.speeds)),
        "speeds": [float(s) for s in imp.speeds],
        "holds": [0.0] + [float(h) for h in imp.holds],
        "acceptance_radius": [0.0] + [float(a) for a in imp.acceptance],
        "yaw": {"mode": "tangent"},
    }
    doc: dict = {
        "name": name,
        "description": "imported from a mission planner file (gcs import)",
        "origin": {"lat": o.lat, "lon": o.lon, "alt": o.alt},
        "vehicle": {"takeoff_altitude": float(alt0)},
        "trajectory": traj,
    }
    local = [np.array([0.0, 0.0, alt0])] + [_local(imp, p) for p in imp.points]
    local += [_local(imp, r) for r in imp.rally]
    for f in imp.fences:
        for lat, lon in f.get("polygon", [f.get("center")]):
            local.append(geo_to_enu(o, lat, lon, o.alt))
    if imp.land_at is not None:
        local.append(geo_to_enu(o, imp.land_at[0], imp.land_at[1], o.alt))
    pts = np.vstack(local)
    top = float(max(DEFAULT_CEILING_M, pts[:, 2].max() + CEILING_ABOVE_M))
    lo, hi = pts.min(axis=0) - BOX_MARGIN_M, pts.max(axis=0) + BOX_MARGIN_M
    doc["safety"] = {
        "geofence_min": [round(float(lo[0]), 1), round(float(lo[1]), 1), -0.5],
        "geofence_max": [round(float(hi[0]), 1), round(float(hi[1]), 1), round(top, 1)],
        "max_altitude": round(top, 1),
    }
    plan: dict = {"land": imp.end != "none"}
    if imp.end == "rtl":
        plan["land_at"] = [0.0, 0.0]
    elif imp.land_at is not None:
        plan["land_at"] = {"lat": imp.land_at[0], "lon": imp.land_at[1]}
    doc["plan"] = plan
    if imp.fences:
        doc["fences"] = [_fence_table(i, f) for i, f in enumerate(imp.fences)]
    if imp.rally:
        doc["rally"] = [{"name": f"rally{i}", "point": r.table()} for i, r in enumerate(imp.rally)]
    return doc


def _fence_table(i: int, f: dict) -> dict:
    out: dict = {"name": f.get("name") or f"fence{i}", "kind": f["kind"]}
    if "polygon" in f:
        out["polygon"] = [{"lat": lat, "lon": lon} for lat, lon in f["polygon"]]
    else:
        out["center"] = {"lat": f["center"][0], "lon": f["center"][1]}
        out["radius"] = float(f["radius"])
    return out


def to_toml(imp: Imported, name: str, source: str) -> str:
    """TOML text of :func:`to_document`, headed by a comment naming the ``source`` file."""
    return f"# imported from {source} by gcs import\n" + tomli_w.dumps(to_document(imp, name))
