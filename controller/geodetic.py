"""Geodetic <-> the station's local ENU frame: PX4's azimuthal-equidistant map projection.

Pure math, no I/O. The station's world frame is ENU (x east, y north, z up, metres) from a
geographic origin; MAVLink's LOCAL_NED on PX4 is the same plane with x north, y east
(``controller.frames`` converts between those two). This module places a latitude/longitude
on that plane exactly as PX4's ``MapProjection`` (``src/lib/geo/geo.cpp``) does, so a point
means the same place to the station and to PX4:

* a sphere of radius :data:`EARTH_RADIUS_M` (6,371,000 m, PX4's CONSTANTS_RADIUS_OF_EARTH);
* the azimuthal-equidistant projection about the origin (lat0, lon0): the point at angular
  distance c from the origin (cos c = sin lat0 sin lat + cos lat0 cos lat cos dlon) lies at
  R c / sin c times (cos lat0 sin lat - sin lat0 cos lat cos dlon) north and
  (cos lat sin dlon) east (k = c / sin c, 1 at the origin);
* its inverse (``reproject``): lat = asin(cos c sin lat0 + x sin c cos lat0 / c),
  lon = lon0 + atan2(y sin c, c cos lat0 cos c - x sin lat0 sin c), with x north and y east
  in radians of arc and c = hypot(x, y);
* altitude is not projected: z up = altitude AMSL - the origin's altitude AMSL (PX4's local
  z is the same difference, down).

Angles in degrees at the interface (latitude north positive, longitude east positive),
float64 throughout (PX4 rounds x, y to float32: <= 0.12 mm at 2 km).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: PX4's CONSTANTS_RADIUS_OF_EARTH (m): the sphere of its map projection.
EARTH_RADIUS_M = 6_371_000.0


@dataclass(frozen=True)
class GeoPoint:
    """A geographic point: latitude, longitude (degrees, WGS84 numbers on PX4's sphere) and
    altitude (m above mean sea level)."""

    lat: float
    lon: float
    alt: float

    def __post_init__(self) -> None:
        check_lat_lon(self.lat, self.lon)
        if not math.isfinite(self.alt):
            raise ValueError(f"altitude must be a finite number of metres, got {self.alt}")


def check_lat_lon(lat: float, lon: float) -> None:
    """Raise ValueError unless -90 <= lat <= 90 and -180 <= lon <= 180 (degrees), finite."""
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise ValueError(f"latitude {lat} is not within -90..90 degrees")
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise ValueError(f"longitude {lon} is not within -180..180 degrees")


class MapProjection:
    """The azimuthal-equidistant projection about ``(lat0, lon0)`` (degrees), as PX4's
    ``MapProjection`` (module docstring). :meth:`project` gives (north, east) metres;
    :meth:`reproject` is its inverse. Both accept scalars or arrays."""

    def __init__(self, lat0: float, lon0: float) -> None:
        check_lat_lon(lat0, lon0)
        self.lat0 = float(lat0)
        self.lon0 = float(lon0)
        self._lat0 = math.radians(lat0)
        self._lon0 = math.radians(lon0)
        self._sin0 = math.sin(self._lat0)
        self._cos0 = math.cos(self._lat0)

    def project(self, lat: float | np.ndarray, lon: float | np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
        """(north m, east m) of latitude/longitude ``lat``, ``lon`` (degrees)."""
        la = np.radians(np.asarray(lat, dtype=float))
        dlo = np.radians(np.asarray(lon, dtype=float)) - self._lon0
        sin_la, cos_la, cos_dlo = np.sin(la), np.cos(la), np.cos(dlo)
        arg = np.clip(self._sin0 * sin_la + self._cos0 * cos_la * cos_dlo, -1.0, 1.0)
        c = np.arccos(arg)
        with np.errstate(invalid="ignore", divide="ignore"):
            k = np.where(np.abs(c) > 0.0, c / np.sin(c), 1.0)
        north = k * (self._cos0 * sin_la - self._sin0 * cos_la * cos_dlo) * EARTH_RADIUS_M
        east = k * cos_la * np.sin(dlo) * EARTH_RADIUS_M
        return north, east

    def reproject(self, north: float | np.ndarray, east: float | np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
        """(lat, lon) degrees of the point ``north``, ``east`` metres from the origin."""
        xr = np.asarray(north, dtype=float) / EARTH_RADIUS_M
        yr = np.asarray(east, dtype=float) / EARTH_RADIUS_M
        c = np.hypot(xr, yr)
        sin_c, cos_c = np.sin(c), np.cos(c)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(c > 0.0, sin_c / np.where(c > 0.0, c, 1.0), 1.0)
        arg = np.clip(cos_c * self._sin0 + xr * ratio * self._cos0, -1.0, 1.0)
        lat = np.arcsin(arg)
        lon = self._lon0 + np.arctan2(yr * sin_c, c * self._cos0 * cos_c - xr * self._sin0 * sin_c)
        lat = np.where(c > 0.0, lat, self._lat0)
        lon = np.where(c > 0.0, lon, self._lon0)
        lon = (lon + math.pi) % (2.0 * math.pi) - math.pi
        return np.degrees(lat), np.degrees(lon)


def geo_to_enu(origin: GeoPoint, lat: float | np.ndarray, lon: float | np.ndarray,
               alt_amsl: float | np.ndarray) -> np.ndarray:
    """ENU metres (x east, y north, z up; shape (..., 3)) of geographic points (degrees, m
    AMSL) relative to ``origin``: the projection horizontally, the altitude difference up."""
    north, east = MapProjection(origin.lat, origin.lon).project(lat, lon)
    up = np.asarray(alt_amsl, dtype=float) - origin.alt
    return np.stack(np.broadcast_arrays(east, north, up), axis=-1)


def enu_to_geo(origin: GeoPoint, enu: np.ndarray) -> np.ndarray:
    """Inverse of :func:`geo_to_enu`: (..., 3) ENU metres -> (..., 3) [lat deg, lon deg,
    alt m AMSL]."""
    p = np.asarray(enu, dtype=float)
    lat, lon = MapProjection(origin.lat, origin.lon).reproject(p[..., 1], p[..., 0])
    return np.stack(np.broadcast_arrays(lat, lon, p[..., 2] + origin.alt), axis=-1)


def great_circle_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Great-circle distance (m) on PX4's sphere between two points (degrees), haversine."""
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2.0) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2.0) ** 2
    return 2.0 * EARTH_RADIUS_M * math.atan2(math.sqrt(a), math.sqrt(max(0.0, 1.0 - a)))
