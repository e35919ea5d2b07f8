"""The vehicle's own mission over the MAVLink mission protocol, station <-> mock in lockstep:
a station-built mission (take-off, waypoints, speed changes, landing, inclusion and exclusion
polygons and circles, rally points) pushed and pulled back on both dialects, item by item and
as a mission; the lists cleared; the mock's GPS messages at a configured home; and a pulled
mission flown on the mock, through every waypoint and inside every fence."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
from test_gcs_flight import ROOT
from tlog_flight import armed_flight, fence_margin

from controller.geodetic import GeoPoint
from gcs.link.mission_protocol import MissionClient, MissionItem, MissionType, same_item
from gcs.mission import load_mission
from gcs.mission_import.cmd import import_file
from gcs.mission_import.vehicle import build_push, pull, push

pytestmark = [pytest.mark.integration, pytest.mark.slow]
DATA = ROOT / "tests" / "gcs" / "data"
PLAN = DATA / "geo_mission.plan"
VEHICLE = ROOT / "missions" / "hover.toml"
HOME = GeoPoint(47.397742, 8.545594, 488.0)


def assert_same_mission(a: Path, b: Path, route_only: bool = False) -> None:
    """The two mission files fly the same: origin, route (points to 1e-6 m, leg speeds,
    holds), take-off height, landing, and (unless ``route_only``) fences and rally points."""
    ma, mb = load_mission(a), load_mission(b)
    assert ma.origin == mb.origin
    pa, pb = ma.reference.path, mb.reference.path
    assert np.allclose(pa.points, pb.points, atol=1e-6)
    assert np.allclose(pa.speeds, pb.speeds) and np.allclose(pa.holds, pb.holds)
    assert ma.vehicle.takeoff_altitude == pytest.approx(mb.vehicle.takeoff_altitude)
    assert ma.plan.land == mb.plan.land
    assert (ma.plan.land_at is None) == (mb.plan.land_at is None)
    if ma.plan.land_at is not None:
        assert np.allclose(ma.plan.land_at, mb.plan.land_at, atol=1e-6)
    if route_only:
        return
    assert len(ma.safety.fences) == len(mb.safety.fences)
    for fa, fb in zip(ma.safety.fences, mb.safety.fences, strict=True):
        assert fa.kind == fb.kind
        if fa.polygon is None:
            assert np.allclose(fa.center, fb.center, atol=1e-6) and fa.radius == fb.radius
        else:
            assert np.allclose(fa.polygon, fb.polygon, atol=1e-6)
    assert np.allclose(np.asarray(ma.rally), np.asarray(mb.rally), atol=1e-6)


@pytest.fixture(scope="module")
def station_mission(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("mission") / "geo.toml"
    path.write_text(import_file(PLAN)[0])
    return path


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_push_then_pull_round_trips_every_list(autopilot: str, station_mission: Path,
                                               lockstep_link, tmp_path: Path) -> None:
    with lockstep_link(VEHICLE, mock_options={"autopilot": autopilot}) as link:
        with MissionClient(link) as mc:
            home = GeoPoint(*mc.home())
            assert mc.ardupilot == (autopilot == "ardupilot")
            assert all(mc.download(t) == [] for t in (MissionType.FENCE, MissionType.RALLY))
        assert home == HOME
        lists = build_push(station_mission, home, autopilot == "ardupilot")
        counts = push(link, lists)
        # 6 mission items (+ home on ArduPilot), polygons of 4 and 3 + 2 circles, 2 rally points
        assert counts == {MissionType.MISSION: 6 + (autopilot == "ardupilot"),
                          MissionType.FENCE: 9, MissionType.RALLY: 2}
        with MissionClient(link) as mc:
            for t, sent in lists.items():
                back = mc.download(t)
                assert len(back) == len(sent)
                skip = 1 if autopilot == "ardupilot" and t is MissionType.MISSION else 0
                assert all(same_item(a, b) for a, b in zip(sent[skip:], back[skip:],
                                                          strict=True)), t
            if autopilot == "ardupilot":  # item 0 reads back as home, absolute
                h0 = mc.download(MissionType.MISSION)[0]
                assert (h0.lat, h0.lon, h0.z, h0.frame) == pytest.approx(
                    (HOME.lat, HOME.lon, HOME.alt, 0), abs=1e-7)
        got = pull(link, "the mock", "pulled")
        (tmp_path / "pulled.toml").write_text(got.text)
        assert_same_mission(tmp_path / "pulled.toml", station_mission)
        assert len(load_mission(tmp_path / "pulled.toml").safety.fences) == 4
        with MissionClient(link) as mc:
            mc.clear(MissionType.ALL)
            assert all(mc.download(t) == [] for t in MissionType if t is not MissionType.ALL)


def test_the_mocks_gps_follows_a_configured_home(lockstep_link) -> None:
    home = (35.0, 139.0, 40.0)
    seen: dict[str, object] = {}
    done = threading.Event()

    def tap(msg: object, _now: float) -> bool:
        kind = msg.get_type()  # type: ignore[attr-defined]
        if kind in ("GLOBAL_POSITION_INT", "GPS_RAW_INT") and kind not in seen:
            seen[kind] = msg
            done.set()
        return False

    with lockstep_link(VEHICLE, mock_options={"home": "35.0,139.0,40.0"}) as link:
        remove = link.add_message_tap(tap)
        link.wait_for(lambda _s: len(seen) == 2, 5.0)
        remove()
        with MissionClient(link) as mc:
            assert mc.home() == pytest.approx(home, abs=1e-7)
    g, r = seen["GLOBAL_POSITION_INT"], seen["GPS_RAW_INT"]
    assert (g.lat, g.lon, g.alt) == (350000000, 1390000000, 40000)  # type: ignore[attr-defined]
    assert (r.lat, r.lon, r.alt) == (350000000, 1390000000, 40000)  # type: ignore[attr-defined]


def wpl_items(path: Path) -> list[MissionItem]:
    """The rows of a "QGC WPL 110" file as wire items (what MAVProxy's loaders send)."""
    out = []
    for line in path.read_text().splitlines()[1:]:
        f = line.split()
        frame, cmd = int(f[2]), int(f[3])
        p1, p2, p3, p4, lat, lon, alt = (float(v) for v in f[4:11])
        scale = 1.0 if frame == 2 else 1e7
        out.append(MissionItem(cmd, frame, (p1, p2, p3, p4), round(lat * scale),
                               round(lon * scale), alt))
    return out


def test_a_pulled_mission_flies(lockstep_link, lockstep_flight, tmp_path: Path) -> None:
    """The vehicle's lists as a planner left them (a WPL mission, fence and rally file),
    pulled and flown: through every waypoint, inside every fence."""
    with lockstep_link(VEHICLE) as link:
        with MissionClient(link) as mc:
            mc.upload(MissionType.MISSION, wpl_items(DATA / "vehicle_mission.waypoints")[1:])
            mc.upload(MissionType.FENCE, wpl_items(DATA / "vehicle_fence.waypoints"))
            mc.upload(MissionType.RALLY, wpl_items(DATA / "vehicle_rally.waypoints"))
        got = pull(link, "the mock", "pulled")
    assert got.counts == {MissionType.MISSION: 5, MissionType.FENCE: 5, MissionType.RALLY: 1}
    path = tmp_path / "pulled.toml"
    path.write_text(got.text)
    m = load_mission(path)
    assert [f.kind.value for f in m.safety.fences] == ["inclusion", "exclusion"]
    assert m.rally and m.plan.land and np.allclose(m.plan.land_at, 0.0)
    flight = lockstep_flight(path)
    assert flight.exit_code == 0, flight.result
    track = armed_flight(flight.tlog)
    assert track.p.shape[0] > 100
    for f in m.safety.fences:
        assert float(fence_margin(track.p, f).min()) > m.safety.fence_margin_m, f.name
    for i, wp in enumerate(m.reference.path.points):
        assert float(np.min(np.linalg.norm(track.p - wp, axis=1))) < 0.3, i


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_round_trip_through_a_lossy_link(autopilot: str, station_mission: Path,
                                         lockstep_link, tmp_path: Path) -> None:
    """10 % of the frames lost each way: re-requests (the vehicle's and the station's) still
    bring every list across."""
    with lockstep_link(VEHICLE, mock_options={"autopilot": autopilot, "loss": 0.1}) as link:
        with MissionClient(link) as mc:
            home = GeoPoint(*mc.home())
        push(link, build_push(station_mission, home, autopilot == "ardupilot"))
        got = pull(link, "the mock", "pulled")
    (tmp_path / "pulled.toml").write_text(got.text)
    assert_same_mission(tmp_path / "pulled.toml", station_mission)


def _cli(*args: str) -> tuple[int, str, str]:
    from typer.testing import CliRunner

    from gcs.cli import app

    r = CliRunner().invoke(app, ["mission", *args])
    return r.exit_code, r.stdout, r.stderr


def test_the_command_in_lockstep(station_mission: Path, tmp_path: Path) -> None:
    """``gcs mission push|pull --lockstep`` against a ``sitl-mock --lockstep`` (each its own
    vehicle: the station's leaving ends a mock's lockstep)."""
    from sitl_mock.testing import running_mock

    with running_mock(lockstep=True) as mock:
        code, out, err = _cli("push", mock.api_url, str(station_mission), "--lockstep")
        assert code == 0, err
        assert "pushed 6 mission, 9 fence, 2 rally item(s)" in out
    with running_mock(lockstep=True) as mock:  # an empty vehicle: nothing to fly
        code, out, err = _cli("pull", mock.api_url, "--lockstep", "-o", str(tmp_path / "x.toml"))
        assert code == 2 and "no waypoint to fly" in err and len(err.strip().splitlines()) == 1
        assert not (tmp_path / "x.toml").exists()
