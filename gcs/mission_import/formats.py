"""Readers of QGroundControl ``.plan`` (JSON) and Mission Planner / MAVProxy ``.waypoints``
("QGC WPL 110" text) files -> :class:`~gcs.mission_import.items.Imported`.

``origin`` (``--origin``): ``"planned-home"`` (the .plan's ``plannedHomePosition``, the
.waypoints' line 0), ``"first"`` (the first mission item with a position; its altitude is
the planned home's, the ground) or an explicit :class:`~controller.geodetic.GeoPoint`.
Every refusal is an :class:`~gcs.mission_import.items.ImportRefused` naming file and item.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from controller.fences import FenceKind, self_intersection
from controller.geodetic import GeoPoint, geo_to_enu
from gcs.mission_import.items import (
    GeoPlace,
    Imported,
    ImportRefused,
    RawItem,
    check_place,
    interpret,
)

#: Cruise speed (m/s) when the file gives none.
DEFAULT_CRUISE_M_S = 0.8


def _f(v: Any) -> float:
    """A JSON number, or NaN for null (QGC writes unused params as null)."""
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise TypeError(f"not a number: {v!r}")
    return float(v)


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number the plan format allows")


def _origin(path: str, mode: str | GeoPoint, home: GeoPoint | None,
            items: list[RawItem]) -> GeoPoint:
    if isinstance(mode, GeoPoint):
        return mode
    if home is None:
        raise ImportRefused(path, "", "no planned home position: give --origin LAT,LON,ALT")
    if mode == "planned-home":
        return home
    if mode == "first":
        first = next((it for it in items if not (it.lat == 0 and it.lon == 0)
                      and math.isfinite(it.lat) and it.command != 178), None)
        if first is None:
            raise ImportRefused(path, "", "--origin first: no item with a position")
        check_place(path, f"item {first.number}", first.lat, first.lon, home)
        return GeoPoint(first.lat, first.lon, home.alt)
    raise ImportRefused(path, "", f"--origin must be planned-home, first or LAT,LON,ALT, "
                        f"got {mode!r}")


def read_plan(path: str | Path, origin: str | GeoPoint = "planned-home",
              skip_unsupported: bool = False) -> Imported:
    """A QGC ``.plan`` file -> :class:`Imported` (module docstring)."""
    p = str(path)
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"), parse_constant=_reject_constant)
    except (OSError, UnicodeDecodeError) as exc:
        raise ImportRefused(p, "", f"cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ImportRefused(p, "", f"not valid JSON (line {exc.lineno}, column {exc.colno}: "
                            f"{exc.msg}); truncated?") from None
    except ValueError as exc:
        raise ImportRefused(p, "", str(exc)) from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        got = doc.get("fileType") if isinstance(doc, dict) else type(doc).__name__
        raise ImportRefused(p, "", f"fileType is {got!r}, not 'Plan': not a QGroundControl plan")
    mission = doc.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise ImportRefused(p, "mission", "no mission.items list")
    items = [_plan_item(p, i + 1, raw) for i, raw in enumerate(mission["items"])]
    home = None
    hp = mission.get("plannedHomePosition")
    if hp is not None:
        try:
            lat, lon, alt = (_f(v) for v in hp)
            check_place(p, "plannedHomePosition", lat, lon, GeoPoint(lat, lon, 0.0))
            home = GeoPoint(lat, lon, alt)
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ImportRefused):
                raise
            raise ImportRefused(p, "plannedHomePosition", f"must be [lat, lon, alt AMSL]: "
                                f"{exc}") from None
    o = _origin(p, origin, home, items)
    try:
        cruise = _f(mission.get("hoverSpeed", DEFAULT_CRUISE_M_S))
    except TypeError as exc:
        raise ImportRefused(p, "mission.hoverSpeed", str(exc)) from None
    imp = interpret(p, items, o, cruise, skip_unsupported)
    imp.fences = _plan_fences(p, doc.get("geoFence") or {}, o)
    imp.rally = _plan_rally(p, doc.get("rallyPoints") or {}, o)
    return imp


def _plan_item(path: str, number: int, raw: Any) -> RawItem:
    where = f"item {number}"
    if not isinstance(raw, dict):
        raise ImportRefused(path, where, "not a JSON object")
    if raw.get("type") == "ComplexItem":
        raise ImportRefused(path, where, f"a complex item ({raw.get('complexItemType')}: a "
                            "survey or corridor scan): the station flies no pattern it did not "
                            "plan; convert it to waypoints in QGC first")
    if raw.get("type") != "SimpleItem":
        raise ImportRefused(path, where, f"unknown item type {raw.get('type')!r}")
    try:
        params = [_f(v) for v in raw["params"]]
        if len(params) != 7:
            raise ValueError(f"params has {len(params)} entries, not 7")
        cmd, frame = raw["command"], raw["frame"]
        if not (isinstance(cmd, int) and isinstance(frame, int)):
            raise ValueError("command and frame must be integers")
    except KeyError as exc:
        raise ImportRefused(path, where, f"no {exc.args[0]}") from None
    except (TypeError, ValueError) as exc:
        raise ImportRefused(path, where, str(exc)) from None
    return RawItem(number, cmd, frame, tuple(params[:4]), params[4], params[5], params[6])


def _polygon_ok(path: str, where: str, verts: list[tuple[float, float]], o: GeoPoint) -> None:
    if len(verts) < 3:
        raise ImportRefused(path, where, f"a polygon needs >= 3 vertices, got {len(verts)}")
    for k, (lat, lon) in enumerate(verts):
        check_place(path, f"{where} vertex {k}", lat, lon, o)
    xy = np.array([geo_to_enu(o, lat, lon, o.alt)[:2] for lat, lon in verts])
    bad = self_intersection(xy)
    if bad is not None:
        i, j = bad
        raise ImportRefused(path, where, f"the polygon intersects itself (edge {i} -> {i + 1} "
                            f"and edge {j} -> {(j + 1) % len(verts)})")


def _plan_fences(path: str, fence: dict, o: GeoPoint) -> list[dict]:
    out: list[dict] = []
    try:
        for i, poly in enumerate(fence.get("polygons", [])):
            where = f"geoFence polygon {i}"
            verts = [(_f(a), _f(b)) for a, b in poly["polygon"]]
            _polygon_ok(path, where, verts, o)
            kind = FenceKind.INCLUSION if poly.get("inclusion", True) else FenceKind.EXCLUSION
            out.append({"kind": str(kind), "polygon": verts})
        for i, c in enumerate(fence.get("circles", [])):
            where = f"geoFence circle {i}"
            lat, lon = (_f(v) for v in c["circle"]["center"])
            r = _f(c["circle"]["radius"])
            check_place(path, where, lat, lon, o)
            if not (math.isfinite(r) and r > 0):
                raise ImportRefused(path, where, f"radius must be > 0 m, got {r}")
            kind = FenceKind.INCLUSION if c.get("inclusion", True) else FenceKind.EXCLUSION
            out.append({"kind": str(kind), "center": (lat, lon), "radius": r})
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, ImportRefused):
            raise
        raise ImportRefused(path, "geoFence", f"malformed: {exc!r}") from None
    return out


def _plan_rally(path: str, rally: dict, o: GeoPoint) -> list[GeoPlace]:
    out = []
    for i, pt in enumerate(rally.get("points", [])):
        try:
            lat, lon, alt = (_f(v) for v in pt)
        except (TypeError, ValueError) as exc:
            raise ImportRefused(path, f"rally point {i}", f"must be [lat, lon, alt]: {exc}") \
                from None
        check_place(path, f"rally point {i}", lat, lon, o)
        if not math.isfinite(alt):
            raise ImportRefused(path, f"rally point {i}", f"altitude is not a number ({alt})")
        out.append(GeoPlace(lat, lon, alt))  # QGC: relative to home
    return out


def read_wpl(path: str | Path, origin: str | GeoPoint = "planned-home",
             skip_unsupported: bool = False, cruise_speed: float = DEFAULT_CRUISE_M_S
             ) -> Imported:
    """A "QGC WPL 110" ``.waypoints`` file -> :class:`Imported`. Line 0 is the home (its
    frame's altitude AMSL); items are numbered as in the file (1 = the first after home)."""
    p = str(path)
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ImportRefused(p, "", f"cannot read: {exc}") from None
    if not lines or not lines[0].startswith("QGC WPL 110"):
        head = lines[0][:40] if lines else "an empty file"
        raise ImportRefused(p, "line 1", f"{head!r} is not the 'QGC WPL 110' header")
    rows = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        f = line.split()
        if len(f) != 12:
            raise ImportRefused(p, f"line {n}", f"{len(f)} fields, not 12 (truncated?)")
        try:
            idx, _cur, frame, cmd = (int(v) for v in f[:4])
            vals = [float(v) for v in f[4:11]]
        except ValueError as exc:
            raise ImportRefused(p, f"line {n}", f"not a number: {exc}") from None
        if any(math.isnan(v) for v in vals[4:]):
            raise ImportRefused(p, f"item {idx}", "NaN in latitude/longitude/altitude")
        rows.append(RawItem(idx, cmd, frame, tuple(vals[:4]), vals[4], vals[5], vals[6]))
    if not rows or rows[0].number != 0:
        raise ImportRefused(p, "line 2", "no home line (index 0)")
    h = rows[0]
    check_place(p, "item 0 (home)", h.lat, h.lon, GeoPoint(h.lat, h.lon, 0.0))
    home = GeoPoint(h.lat, h.lon, h.alt)
    o = _origin(p, origin, home, rows[1:])
    return interpret(p, rows[1:], o, cruise_speed, skip_unsupported)
