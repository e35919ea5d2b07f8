"""A mission imported from a QGroundControl .plan flies on the mock, inside every fence by
the vehicle's own tlog; the report writes its track as GeoJSON; the vehicle's HOME_POSITION
is read as a mission's origin."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_gcs_flight import ROOT, _env
from tlog_flight import armed_flight, fence_margin

from controller.geodetic import geo_to_enu
from gcs.geo_origin import read_vehicle_origin, resolve_at_connect
from gcs.mission import load_mission
from gcs.mission_geo import OriginSource
from gcs.mission_import.cmd import import_file
from sitl_mock.testing import running_mock

pytestmark = [pytest.mark.integration, pytest.mark.slow]
PLAN = ROOT / "tests" / "gcs" / "data" / "geo_mission.plan"
HOME = (47.397742, 8.545594, 488.0)  # the mock's default home


def test_the_mocks_home_position_is_the_missions_origin(tmp_path: Path):
    with running_mock(speed=5) as mock:
        o = read_vehicle_origin(mock.gcs_url, OriginSource.HOME_POSITION, timeout_s=20.0)
        assert (o.lat, o.lon, o.alt) == pytest.approx(HOME, abs=1e-7)
        text = import_file(PLAN)[0].replace(
            "[origin]\nlat = 47.397742\nlon = 8.545594\nalt = 488.0",
            '[origin]\nsource = "home_position"')
        path = tmp_path / "vehicle_origin.toml"
        path.write_text(text)
        m = resolve_at_connect(path, mock.gcs_url, timeout_s=20.0)
    assert m.origin_source == "home_position" and m.origin == o
    assert np.allclose(m.reference.path.points[1],
                       geo_to_enu(o, 47.397772, 8.545594, 490.0), atol=1e-6)


@pytest.mark.cpu_paced
def test_imported_plan_flies_inside_its_fences(tmp_path: Path):
    mission_path = tmp_path / "geo_mission.toml"
    mission_path.write_text(import_file(PLAN)[0])
    m = load_mission(mission_path)
    out = tmp_path / "run"
    res = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "run", str(mission_path), "--headless", "--lockstep",
         "--out", str(out), "--quiet"],
        cwd=ROOT, capture_output=True, text=True, timeout=300, env=_env())
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    flight = armed_flight(out / "telemetry.tlog")
    assert flight.armed_ever and flight.p.shape[0] > 100
    for f in m.safety.fences:  # every position the vehicle reported, armed
        worst = float(fence_margin(flight.p, f).min())
        assert worst > m.safety.fence_margin_m, (f.name, worst)
    for i, wp in enumerate(m.reference.path.points):  # it went to every waypoint
        d = np.min(np.linalg.norm(flight.p - wp, axis=1))
        assert d < 0.3, (i, d)
    rep = subprocess.run([sys.executable, "-m", "gcs.cli", "report", str(out)], cwd=ROOT,
                         capture_output=True, text=True, timeout=300, env=_env())
    assert rep.returncode == 0, rep.stderr[-2000:]
    doc = json.loads((out / "track.geojson").read_text())
    flown = next(f for f in doc["features"] if f["properties"]["kind"] == "flown")
    lon, lat, alt = np.asarray(flown["geometry"]["coordinates"]).T
    # the track is where the tlog says, on the map: its far corner ~ (3.8 m E, 3.3 m N)
    assert abs(lat.max() - 47.397772) < 0.3 / 111_195
    assert abs(lon.max() - 8.545644) < 0.3 / (111_195 * math.cos(math.radians(47.4)))
    assert (out / "map.png").stat().st_size > 0
