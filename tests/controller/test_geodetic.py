"""controller.geodetic against PX4's MapProjection numbers and an independent formulation.

The reference here is not the module's formula: it is the azimuthal-equidistant projection
written from 3-D unit vectors (angular distance from the cross/dot product, initial bearing
from the spherical triangle), x = R c cos(bearing), y = R c sin(bearing), in float64. PX4's
own published numbers (test_geo.cpp) are checked too.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.geodetic import (
    EARTH_RADIUS_M,
    GeoPoint,
    MapProjection,
    enu_to_geo,
    geo_to_enu,
    great_circle_m,
)

HOME = (47.397742, 8.545594)  # PX4 SIH's default home


def _unit(lat: float, lon: float) -> np.ndarray:
    la, lo = math.radians(lat), math.radians(lon)
    return np.array([math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)])


def reference_north_east(lat0: float, lon0: float, lat: float, lon: float) -> tuple[float, float]:
    """Azimuthal equidistant from unit vectors: distance along the great circle, bearing."""
    a, b = _unit(lat0, lon0), _unit(lat, lon)
    c = math.atan2(float(np.linalg.norm(np.cross(a, b))), float(a @ b))
    la0, la, dlo = math.radians(lat0), math.radians(lat), math.radians(lon - lon0)
    bearing = math.atan2(
        math.sin(dlo) * math.cos(la),
        math.cos(la0) * math.sin(la) - math.sin(la0) * math.cos(la) * math.cos(dlo),
    )
    return EARTH_RADIUS_M * c * math.cos(bearing), EARTH_RADIUS_M * c * math.sin(bearing)


def destination(lat: float, lon: float, bearing: float, dist: float) -> tuple[float, float]:
    """The point ``dist`` m from (lat, lon) at initial ``bearing`` (rad from north), sphere."""
    la, lo, r = math.radians(lat), math.radians(lon), dist / EARTH_RADIUS_M
    la2 = math.asin(math.sin(la) * math.cos(r) + math.cos(la) * math.sin(r) * math.cos(bearing))
    lo2 = lo + math.atan2(math.sin(bearing) * math.sin(r) * math.cos(la),
                          math.cos(r) - math.sin(la) * math.sin(la2))
    return math.degrees(la2), math.degrees(lo2)


@pytest.mark.parametrize("origin", [HOME, (0.0, 0.0), (-33.0, 18.0), (69.5, -140.2)])
def test_projection_matches_the_reference_within_1_mm_over_2_km(origin: tuple[float, float]):
    rng = np.random.default_rng(7)
    proj = MapProjection(*origin)
    worst = 0.0
    for _ in range(400):
        n, e = rng.uniform(-2000.0, 2000.0, 2)
        lat, lon = destination(*origin, math.atan2(e, n), math.hypot(n, e))
        ref_n, ref_e = reference_north_east(*origin, lat, lon)
        got_n, got_e = proj.project(lat, lon)
        worst = max(worst, math.hypot(float(got_n) - ref_n, float(got_e) - ref_e))
        # the point was placed at (n, e) by distance and bearing: equidistance
        assert math.hypot(float(got_n) - n, float(got_e) - e) < 1e-3
    assert worst < 1e-3, worst


def test_px4_published_numbers():
    # test_geo.cpp MapProjectionAbsolute: 1 degree north of (0, 0) is ~111195 m north, 0 east
    n, e = MapProjection(0.0, 0.0).project(1.0, 0.0)
    assert abs(float(n) - 111195.0) < 2.0 and float(e) == 0.0
    assert abs(float(n) - EARTH_RADIUS_M * math.pi / 180.0) < 1e-6
    # test_geo.cpp reprojectProject on its fixture reference: (0.5, 1) m round-trips
    proj = MapProjection(473566094 / 1e7, 85190237 / 1e7)
    lat, lon = proj.reproject(0.5, 1.0)
    n, e = proj.project(lat, lon)
    assert abs(float(n) - 0.5) < 1e-9 and abs(float(e) - 1.0) < 1e-9


def test_round_trip_and_known_distances():
    proj = MapProjection(*HOME)
    rng = np.random.default_rng(3)
    ne = rng.uniform(-2000.0, 2000.0, (500, 2))
    lat, lon = proj.reproject(ne[:, 0], ne[:, 1])
    n, e = proj.project(lat, lon)
    assert np.max(np.hypot(n - ne[:, 0], e - ne[:, 1])) < 1e-6
    # 1000 m at 45 degrees: 707.107 m north and east, and the haversine distance is 1000 m
    lat, lon = destination(*HOME, math.radians(45.0), 1000.0)
    n, e = proj.project(lat, lon)
    assert abs(float(n) - 1000 / math.sqrt(2)) < 1e-3 and abs(float(e) - 1000 / math.sqrt(2)) < 1e-3
    assert abs(great_circle_m(*HOME, lat, lon) - 1000.0) < 1e-6
    # the origin itself
    n, e = proj.project(*HOME)
    assert float(n) == 0.0 and float(e) == 0.0


def test_enu_order_and_altitude():
    origin = GeoPoint(HOME[0], HOME[1], 488.0)
    lat, lon = destination(HOME[0], HOME[1], math.radians(90.0), 100.0)  # 100 m east
    p = geo_to_enu(origin, lat, lon, 498.0)
    assert np.allclose(p, [100.0, 0.0, 10.0], atol=1e-6)
    back = enu_to_geo(origin, p)
    assert np.allclose(back, [lat, lon, 498.0], atol=1e-10)


@pytest.mark.parametrize("lat,lon", [(91.0, 0.0), (-90.5, 0.0), (0.0, 181.0), (math.nan, 0.0)])
def test_bad_coordinates_are_refused(lat: float, lon: float):
    with pytest.raises(ValueError, match="latitude|longitude"):
        GeoPoint(lat, lon, 0.0)
