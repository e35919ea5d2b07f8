"""The record on a map: a geographic mission's flown track as GeoJSON, and its map plot.

``track.geojson`` (RFC 7946: coordinates [lon, lat, alt m AMSL], WGS84 numbers on PX4's
sphere via ``controller.geodetic``) is written beside the run's telemetry.tlog by
``gcs report``: a FeatureCollection of the flown track (LineString, from the run's
``flight.csv``: every LOCAL_POSITION_NED between arming and disarm, ENU m), the reference
(LineString), every fence (Polygon; a circle as a 72-gon, with its ``radius_m``) and every
rally point (Point). ``map.png`` draws the same in longitude/latitude.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from controller.geodetic import enu_to_geo
from gcs.mission import Mission

CIRCLE_VERTICES = 72


def _lonlat(mission: Mission, enu: np.ndarray) -> list[list[float]]:
    g = enu_to_geo(mission.origin, np.asarray(enu, dtype=float))  # type: ignore[arg-type]
    return [[float(lon), float(lat), round(float(alt), 3)] for lat, lon, alt in g]


def _fence_ring(f: Any) -> np.ndarray:
    if f.polygon is not None:
        xy = np.asarray(f.polygon, dtype=float)
    else:
        a = np.linspace(0.0, 2.0 * math.pi, CIRCLE_VERTICES, endpoint=False)
        xy = f.center + f.radius * np.column_stack([np.cos(a), np.sin(a)])
    xy = np.vstack([xy, xy[:1]])
    return np.column_stack([xy, np.zeros(len(xy))])


def track_geojson(mission: Mission, flown_enu: np.ndarray) -> dict[str, Any]:
    """The FeatureCollection (module docstring) for ``mission`` (with an origin) and the
    flown positions ``flown_enu`` ((n, 3) ENU m)."""
    if mission.origin is None:
        raise ValueError("a local-ENU mission has no place on the map")
    T = float(mission.plan.track_duration_s)
    ref = mission.reference.sample_many(np.linspace(0.0, T, 200)).eta[:, 0:3]
    feats: list[dict[str, Any]] = [
        {"type": "Feature", "properties": {"kind": "flown", "mission": mission.name},
         "geometry": {"type": "LineString", "coordinates": _lonlat(mission, flown_enu)}},
        {"type": "Feature", "properties": {"kind": "reference"},
         "geometry": {"type": "LineString", "coordinates": _lonlat(mission, ref)}},
    ]
    for f in mission.safety.fences:
        props: dict[str, Any] = {"kind": f"fence_{f.kind}", "name": f.name}
        if f.polygon is None:
            props["radius_m"] = float(f.radius)
        ring = [c[:2] for c in _lonlat(mission, _fence_ring(f))]
        feats.append({"type": "Feature", "properties": props,
                      "geometry": {"type": "Polygon", "coordinates": [ring]}})
    for i, r in enumerate(mission.rally):
        feats.append({"type": "Feature", "properties": {"kind": "rally", "index": i},
                      "geometry": {"type": "Point",
                                   "coordinates": _lonlat(mission, np.asarray([r]))[0]}})
    o = mission.origin
    return {"type": "FeatureCollection",
            "properties": {"origin": [o.lon, o.lat, o.alt], "projection":
                           "PX4 azimuthal equidistant, R 6371000 m"},
            "features": feats}


def write_map(run: Path, mission: Mission, flown_enu: np.ndarray) -> tuple[Path, Path]:
    """Write ``track.geojson`` and ``map.png`` (lon/lat axes) into ``run``; their paths."""
    # lazy: matplotlib only for a geographic mission's map; gcs.report_plots, loaded first,
    # chose its Agg backend
    import matplotlib.pyplot as plt

    doc = track_geojson(mission, flown_enu)
    gj = run / "track.geojson"
    gj.write_text(json.dumps(doc) + "\n", encoding="utf-8")
    fig, ax = plt.subplots(figsize=(6.5, 6))
    for feat in doc["features"]:
        kind, geom = feat["properties"]["kind"], feat["geometry"]
        c = np.asarray(geom["coordinates"][0] if geom["type"] == "Polygon"
                       else geom["coordinates"], dtype=float).reshape(-1, 2 if
                                                                      geom["type"] == "Polygon"
                                                                      else 3)
        if kind == "flown":
            ax.plot(c[:, 0], c[:, 1], color="C0", label="flown")
        elif kind == "reference":
            ax.plot(c[:, 0], c[:, 1], "--", color="0.5", label="reference")
        elif kind.startswith("fence"):
            color = "C2" if kind.endswith("inclusion") else "C3"
            ax.fill(c[:, 0], c[:, 1], color=color, alpha=0.12)
            ax.plot(c[:, 0], c[:, 1], color=color, lw=0.8)
        elif kind == "rally":
            ax.plot(c[:, 0], c[:, 1], "^", color="C1")
    o = mission.origin
    ax.plot([o.lon], [o.lat], "k+", ms=10, label="origin")  # type: ignore[union-attr]
    ax.set_xlabel("longitude (deg)")
    ax.set_ylabel("latitude (deg)")
    ax.set_aspect(1.0 / math.cos(math.radians(o.lat)))  # type: ignore[union-attr]
    ax.ticklabel_format(useOffset=False)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{mission.name} on the map (fences: inclusion green, exclusion red)")
    fig.tight_layout()
    png = run / "map.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return gj, png
