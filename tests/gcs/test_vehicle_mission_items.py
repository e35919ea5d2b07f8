"""The vehicle's mission items <-> the station's mission (gcs.mission_import.vehicle_items),
without a vehicle: what a pull keeps and refuses (item named), and what a push sends."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from controller.geodetic import GeoPoint
from gcs.link.mission_protocol import MissionItem, MissionType, item_from_message, same_item
from gcs.mission import load_mission, parse_mission
from gcs.mission_import.cmd import import_file
from gcs.mission_import.items import ImportRefused
from gcs.mission_import.toml_out import to_toml
from gcs.mission_import.vehicle import build_push
from gcs.mission_import.vehicle_items import to_imported, to_items

DATA = Path(__file__).parent / "data"
HOME = GeoPoint(47.397742, 8.545594, 488.0)
MIS, FEN, RAL = MissionType.MISSION, MissionType.FENCE, MissionType.RALLY


def it(cmd: int, lat: float = 47.39776, lon: float = 8.54562, z: float = 2.0, frame: int = 3,
       p: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)) -> MissionItem:
    return MissionItem(cmd, frame, p, round(lat * 1e7), round(lon * 1e7), z)


TAKEOFF, WP, LAND, RTL, SPEED = it(22, z=1.5), it(16), it(21, z=0.0), it(20, 0, 0, 0, 2), \
    it(178, 0, 0, 0, 2, (1.0, 0.4, -1.0, 0.0))


def square(cmd: int = 5001, n: int = 4) -> list[MissionItem]:
    corners = [(47.3977, 8.54554), (47.3978, 8.54554), (47.3978, 8.54566), (47.3977, 8.54566)]
    return [it(cmd, lat, lon, 0.0, 0, (float(n), 0, 0, 0)) for lat, lon in corners[:n]]


def pulled(lists: dict, item0_home: bool = False, skip: bool = False):
    imp = to_imported("vehicle", lists, HOME, item0_home, 0.8, skip)
    parse_mission(to_toml(imp, "pulled", "vehicle"))  # what a pull writes validates
    return imp


def test_a_pulled_mission_with_fences_and_rally() -> None:
    imp = pulled({MIS: [TAKEOFF, SPEED, WP, RTL],
                  FEN: square() + [it(5004, 47.39778, 8.54556, 0, 0, (1.5, 0, 0, 0))],
                  RAL: [it(5100, 47.39775, 8.5456, 3.0)]})
    assert imp.takeoff_altitude == 1.5 and imp.end == "rtl" and imp.speeds == [0.4]
    assert [(p.lat, p.lon, p.alt, p.amsl) for p in imp.points] == [(47.39776, 8.54562, 2.0,
                                                                     False)]
    assert [f["kind"] for f in imp.fences] == ["inclusion", "exclusion"]
    assert len(imp.fences[0]["polygon"]) == 4 and imp.fences[1]["radius"] == 1.5
    assert imp.rally[0].alt == 3.0 and not imp.rally[0].amsl


def test_ardupilot_item_zero_is_home_and_not_flown() -> None:
    home_item = it(16, HOME.lat, HOME.lon, HOME.alt, 0)
    imp = pulled({MIS: [home_item, TAKEOFF, WP, LAND]}, item0_home=True)
    assert len(imp.points) == 1 and imp.end == "land"


def test_float32_params_come_back_as_written() -> None:
    wire = it(178, 0, 0, 0, 2, (1.0, 0.6000000238418579, -1.0, 0.0))
    imp = pulled({MIS: [TAKEOFF, wire, WP]})
    assert imp.speeds == [0.6]


@pytest.mark.parametrize("lists, where, words", [
    ({MIS: [TAKEOFF, it(177, 0, 0, 0, 2, (1, 2, 0, 0)), WP]}, "item 1", "DO_JUMP"),
    ({MIS: [TAKEOFF, it(16, frame=10)]}, "item 1", "terrain frame"),
    ({MIS: [TAKEOFF, WP, LAND, WP]}, "item 3", "after the landing"),
    ({MIS: [TAKEOFF, it(16, 91.0)]}, "item 1", "latitude 91.0"),
    ({MIS: [TAKEOFF, it(16, 47.6)]}, "item 1", "km from the origin"),
    ({MIS: [TAKEOFF]}, "", "no waypoint to fly"),
    ({MIS: [TAKEOFF, WP], FEN: square(n=3)[:2]}, "fence item 0", "3 consecutive"),
    ({MIS: [TAKEOFF, WP], FEN: square()[:2] + square(5002)[2:]}, "fence item 0",
     "consecutive"),
    ({MIS: [TAKEOFF, WP], FEN: [square()[i] for i in (0, 2, 1, 3)]}, "fence item 0",
     "intersects itself"),
    ({MIS: [TAKEOFF, WP], FEN: [it(5003, 47.3977, 8.5455, 0, 0, (0.0, 0, 0, 0))]},
     "fence item 0", "radius"),
    ({MIS: [TAKEOFF, WP], FEN: [it(16)]}, "fence item 0", "not a fence item"),
    ({MIS: [TAKEOFF, WP], RAL: [it(16)]}, "rally item 0", "not a rally point"),
    ({MIS: [TAKEOFF, WP], RAL: [it(5100, z=math.nan)]}, "rally item 0", "not a number"),
])
def test_pull_refusals_name_the_item(lists: dict, where: str, words: str) -> None:
    with pytest.raises(ImportRefused) as exc:
        pulled(lists)
    assert exc.value.where == where and words in str(exc.value), str(exc.value)
    assert str(exc.value).startswith("vehicle: ")


def test_skip_unsupported_and_the_fence_return_point() -> None:
    imp = pulled({MIS: [TAKEOFF, it(177, 0, 0, 0, 2, (1, 2, 0, 0)), WP],
                  FEN: [it(5000, frame=0)] + square()}, skip=True)
    assert len(imp.points) == 1 and len(imp.fences) == 1
    assert any("item 1: skipped" in w for w in imp.warnings)
    assert any("fence item 0: fence return point left out" in w for w in imp.warnings)


def _station_mission(tmp_path: Path) -> Path:
    path = tmp_path / "geo.toml"
    path.write_text(import_file(DATA / "geo_mission.plan")[0])
    return path


def test_push_items_per_dialect(tmp_path: Path) -> None:
    path = _station_mission(tmp_path)
    px4 = build_push(path, HOME, False)
    ap = build_push(path, HOME, True)
    assert ap[MIS][0] == MissionItem(16, 0, (0.0, 0.0, 0.0, 0.0), 473977420, 85455940, 488.0)
    assert ap[MIS][1:] == px4[MIS] and ap[FEN] == px4[FEN] and ap[RAL] == px4[RAL]
    cmds = [i.command for i in px4[MIS]]
    assert cmds[0] == 22 and cmds[-1] in (20, 21) and 178 in cmds
    assert all(i.frame in (2, 3) for i in px4[MIS])
    runs = [i for i in px4[FEN] if i.command in (5001, 5002)]
    assert all(int(i.params[0]) in (3, 4) for i in runs) and len(runs) == 7
    assert sum(i.command in (5003, 5004) for i in px4[FEN]) == 2
    assert all(i.frame == 0 and i.z == 0.0 for i in px4[FEN])
    assert all(i.command == 5100 and i.frame == 3 for i in px4[RAL])


def test_push_shifts_altitudes_to_the_vehicles_home(tmp_path: Path) -> None:
    path = _station_mission(tmp_path)
    low_home = GeoPoint(HOME.lat, HOME.lon, HOME.alt - 10.0)
    a, b = build_push(path, HOME, False), build_push(path, low_home, False)
    for x, y in zip(a[MIS], b[MIS], strict=True):
        if x.frame == 3:
            assert y.z == pytest.approx(x.z + 10.0)
    assert all(y.z == pytest.approx(x.z + 10.0) for x, y in zip(a[RAL], b[RAL], strict=True))


def test_a_local_mission_is_placed_at_home(tmp_path: Path) -> None:
    root = Path(__file__).resolve().parents[2]
    lists = to_items(load_mission(root / "missions" / "waypoints.toml"), HOME, HOME, False)
    first = lists[MIS][0]
    assert first.command == 22 and (first.x, first.y) == (473977420, 85455940)


def test_push_refuses_what_has_no_waypoint_form(tmp_path: Path) -> None:
    from gcs.mission_import.export import ExportRefused

    root = Path(__file__).resolve().parents[2]
    with pytest.raises(ExportRefused):
        build_push(root / "missions" / "circle.toml", HOME, False)


def test_item_from_a_float_message_and_same_item() -> None:
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, 1, 1)
    msg = mav.mission_item_encode(255, 190, 3, 3, 16, 0, 1, 2.0, 0.5, 0, 0, 47.3979, 8.5458,
                                  6.0, 0)
    got = item_from_message(msg)
    assert got.x == pytest.approx(473979000, abs=40) and got.frame == 3
    assert same_item(got, MissionItem(16, 6, (2.0, 0.5, 0, 0), got.x + 1, got.y, 7.0))
    assert not same_item(got, MissionItem(21, 3, (2.0, 0.5, 0, 0), got.x, got.y, 6.0))
