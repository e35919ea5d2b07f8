"""A mission placed at the vehicle's own origin (``[origin] source = "home_position"`` /
``"gps_global_origin"``) flies with `gcs run --headless` (and the TUI places it the same way):
on the bundled mock at its home (its ``home`` option), and with --connect at what the vehicle
reports; summary.json records the
origin it was flown with, and `gcs report` draws the run on the map from it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_gcs_flight import ROOT, _env

from controller.geodetic import GeoPoint, geo_to_enu
from gcs.geo_origin import read_vehicle_origin
from gcs.mission_geo import OriginSource
from gcs.mission_import.cmd import import_file
from sitl_mock.testing import running_mock

pytestmark = [pytest.mark.integration]
PLAN = ROOT / "tests" / "gcs" / "data" / "geo_mission.plan"
FIXED = "[origin]\nlat = 47.397742\nlon = 8.545594\nalt = 488.0"


def _vehicle_origin_mission(tmp: Path, source: OriginSource) -> Path:
    text = import_file(PLAN)[0]
    assert FIXED in text
    path = tmp / f"{source}.toml"
    path.write_text(text.replace(FIXED, f'[origin]\nsource = "{source}"'))
    return path


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gcs.cli", "run", *args, "--quiet"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, env=_env())


def test_on_the_bundled_mock_it_flies_at_the_mocks_home_and_the_report_maps_it(tmp_path):
    mission = _vehicle_origin_mission(tmp_path, OriginSource.HOME_POSITION)
    out = tmp_path / "run"
    home = "47.39776,8.54561,490"  # 2.0 m north, 1.2 m east and 2 m above the plan's
    p = _run(str(mission), "--headless", "--lockstep", "--out", str(out),
             "--mock-option", f"home={home}")
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["origin"] == {"lat": 47.39776, "lon": 8.54561, "alt": 490.0,
                           "source": "home_position"}
    rep = subprocess.run([sys.executable, "-m", "gcs.cli", "report", str(out)], cwd=ROOT,
                         capture_output=True, text=True, timeout=300, env=_env())
    assert rep.returncode == 0, rep.stderr
    track = json.loads((out / "track.geojson").read_text())
    assert track["properties"]["origin"] == [8.54561, 47.39776, 490.0]


def test_with_connect_it_flies_at_the_origin_the_vehicle_reports(tmp_path):
    mission = _vehicle_origin_mission(tmp_path, OriginSource.GPS_GLOBAL_ORIGIN)
    out = tmp_path / "run"
    home = (47.39775, 8.5456, 489.0)
    with running_mock(lockstep=True, home=",".join(map(str, home)),
                      log=str(tmp_path / "mock")) as mock:
        told = read_vehicle_origin(mock.gcs_url, OriginSource.GPS_GLOBAL_ORIGIN, 10.0)
        assert (told.lat, told.lon, told.alt) == pytest.approx(home, abs=1e-7)
        p = _run(str(mission), "--headless", "--lockstep", "--connect", mock.gcs_url,
                 "--out", str(out))
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["origin"]["source"] == "gps_global_origin"
    assert (s["origin"]["lat"], s["origin"]["lon"], s["origin"]["alt"]) == pytest.approx(home)
    # the vehicle passed over the plan's first waypoint where that origin puts it
    wp = geo_to_enu(GeoPoint(*home), 47.397772, 8.545594, home[2])[:2]
    flown = np.loadtxt(out / "flight.csv", delimiter=",", skiprows=1, usecols=(2, 3))
    assert np.min(np.linalg.norm(flown - wp, axis=1)) < 0.3


def test_a_vehicle_origin_far_from_the_plan_is_refused_before_arming(tmp_path):
    mission = _vehicle_origin_mission(tmp_path, OriginSource.HOME_POSITION)
    p = _run(str(mission), "--headless", "--lockstep", "--out", str(tmp_path / "run"),
             "--mock-option", "home=35.0,139.0,40")
    assert p.returncode == 2, p.stdout + p.stderr
    assert "km from the origin (35.0, 139.0)" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "run").exists()


def test_a_vehicle_that_does_not_tell_its_origin_is_refused_before_arming(tmp_path):
    mission = _vehicle_origin_mission(tmp_path, OriginSource.HOME_POSITION)
    p = _run(str(mission), "--headless", "--connect", "udpin:127.0.0.1:9", "--out",
             str(tmp_path / "run"))
    assert p.returncode == 2, p.stdout + p.stderr
    assert "[origin] source = 'home_position'" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "run").exists()


def test_the_terminal_station_places_it_as_the_headless_flight_does(tmp_path):
    """The TUI's screen (app) and its flight process (child) load such a mission at the
    bundled mock's home, as `gcs run --headless` does (no vehicle needed to show it)."""
    from gcs.tui.app import GroundStationApp
    from gcs.tui.child import _placed
    from gcs.tui.session_config import SessionConfig

    mission = _vehicle_origin_mission(tmp_path, OriginSource.HOME_POSITION)
    home = {"home": "47.39776,8.54561,490"}
    shown = GroundStationApp(mission_path=mission, mock_options=home)._placed(mission)
    flown = _placed(SessionConfig(mission_path=mission, mock_options=tuple(home.items())))
    assert shown.origin == flown.origin == GeoPoint(47.39776, 8.54561, 490.0)
    assert np.allclose(shown.reference.path.points[1], flown.reference.path.points[1])
