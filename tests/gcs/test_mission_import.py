"""`gcs import` / `gcs export`: the hand-made fixtures (every handled item, inclusion and
exclusion polygons and circles, rally points), the round trip, and every refusal (exit 2,
file + item + reason, no traceback)."""

from __future__ import annotations

import copy
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from controller.fences import FenceKind
from controller.geodetic import GeoPoint, geo_to_enu
from gcs.cli import app
from gcs.mission import parse_mission
from gcs.mission_import.cmd import import_file
from gcs.mission_import.export import to_plan
from gcs.mission_import.items import ImportRefused

DATA = Path(__file__).parent / "data"
PLAN, WPL = DATA / "geo_mission.plan", DATA / "geo_mission.waypoints"
HOME = GeoPoint(47.397742, 8.545594, 488.0)


def _doc(text: str) -> dict:
    return tomllib.loads(text)


def test_plan_import_maps_every_item():
    text, warnings = import_file(PLAN)
    assert warnings == []
    m = parse_mission(text, "imported.toml")
    d = _doc(text)["trajectory"]
    assert m.vehicle.takeoff_altitude == 2.0  # NAV_TAKEOFF
    assert d["holds"] == [0.0, 1.0, 2.0, 0.0]  # NAV_WAYPOINT hold, NAV_LOITER_TIME
    assert d["acceptance_radius"] == [0.0, 0.5, 0.0, 0.8]
    assert d["speeds"] == [0.8, 0.6, 0.6]  # hoverSpeed, then DO_CHANGE_SPEED
    assert d["points"][3] == {"lat": 47.397742, "lon": 8.545644, "amsl": 490.0}  # frame 0
    pts = m.reference.path.points
    assert np.allclose(pts[0], [0, 0, 2.0])
    assert np.allclose(pts[2], geo_to_enu(HOME, 47.397772, 8.545644, 490.5))
    assert m.plan.land and m.plan.land_at == (0.0, 0.0)  # NAV_RETURN_TO_LAUNCH
    kinds = [(f.kind, f.polygon is not None) for f in m.safety.fences]
    assert kinds == [(FenceKind.INCLUSION, True), (FenceKind.EXCLUSION, True),
                     (FenceKind.INCLUSION, False), (FenceKind.EXCLUSION, False)]
    assert len(m.rally) == 2 and m.rally[0][2] == pytest.approx(3.0)
    assert m.origin == HOME


def test_wpl_import_lands_at_its_land_item():
    text, _ = import_file(WPL)
    m = parse_mission(text, "imported.toml")
    land = geo_to_enu(HOME, 47.397742, 8.545624, 488.0)
    assert m.plan.land and np.allclose(m.plan.land_at, land[:2])
    assert _doc(text)["trajectory"]["holds"] == [0.0, 1.0, 2.0, 0.0]


def test_import_export_import_is_the_same_mission(tmp_path: Path):
    text, _ = import_file(PLAN)
    m1 = parse_mission(text, "a.toml")
    plan = tmp_path / "again.plan"
    plan.write_text(json.dumps(to_plan(m1)))
    text2, _ = import_file(plan, name="geo_mission")
    m2 = parse_mission(text2, "b.toml")
    assert np.allclose(m1.reference.path.points, m2.reference.path.points, atol=1e-6)
    for attr in ("speeds", "holds"):
        assert np.allclose(getattr(m1.reference.path, attr), getattr(m2.reference.path, attr))
    d1, d2 = _doc(text)["trajectory"], _doc(text2)["trajectory"]
    assert d1["acceptance_radius"] == d2["acceptance_radius"]
    assert m1.plan.land_at == m2.plan.land_at
    assert m1.vehicle.takeoff_altitude == m2.vehicle.takeoff_altitude
    assert m1.origin == m2.origin
    for f1, f2 in zip(m1.safety.fences, m2.safety.fences, strict=True):
        assert f1.kind == f2.kind and f1.radius == pytest.approx(f2.radius)
        a = f1.polygon if f1.polygon is not None else f1.center
        b = f2.polygon if f2.polygon is not None else f2.center
        assert np.allclose(a, b, atol=1e-6)
    assert np.allclose(m1.rally, m2.rally, atol=1e-6)
    assert m1.safety.geofence_max.tolist() == m2.safety.geofence_max.tolist()


def _plan_with(tmp_path: Path, edit) -> Path:
    doc = json.loads(PLAN.read_text())
    doc = copy.deepcopy(doc)
    edit(doc)
    p = tmp_path / "bad.plan"
    p.write_text(json.dumps(doc))
    return p


def _item(doc: dict, i: int) -> dict:
    return doc["mission"]["items"][i]


BAD_PLANS = {
    "wrong fileType": (lambda d: d.update(fileType="GeoFence"), "fileType is 'GeoFence'"),
    "unknown command": (lambda d: _item(d, 1).update(command=31999), "item 2: unknown command"),
    "DO_JUMP": (lambda d: _item(d, 2).update(command=177), "item 3: DO_JUMP (177)"),
    "terrain frame": (lambda d: _item(d, 1).update(frame=10), "item 2: NAV_WAYPOINT in a terrain"),
    "latitude out of range": (lambda d: _item(d, 1)["params"].__setitem__(4, 91.5),
                              "item 2: latitude 91.5 is outside"),
    "null latitude": (lambda d: _item(d, 1)["params"].__setitem__(4, None),
                      "item 2: latitude is not a number"),
    "survey": (lambda d: d["mission"]["items"].insert(1, {"type": "ComplexItem",
                                                           "complexItemType": "survey"}),
               "item 2: a complex item (survey"),
    "self-intersecting polygon": (
        lambda d: d["geoFence"]["polygons"][0].update(polygon=[
            [47.397652, 8.545464], [47.397832, 8.545724], [47.397832, 8.545464],
            [47.397652, 8.545724]]), "geoFence polygon 0: the polygon intersects itself"),
    "origin 10,000 km away": (lambda d: d["mission"].update(plannedHomePosition=[-40.0, 100.0, 0]),
                              "km from the origin"),
    "item after the landing": (lambda d: d["mission"]["items"].append(
        copy.deepcopy(_item(d, 1))), "item 7: NAV_WAYPOINT after the landing"),
}


@pytest.mark.parametrize("case", sorted(BAD_PLANS))
def test_bad_plans_are_refused_with_exit_2(tmp_path: Path, case: str):
    edit, words = BAD_PLANS[case]
    p = _plan_with(tmp_path, edit)
    res = CliRunner().invoke(app, ["import", str(p), "-o", str(tmp_path / "out.toml")])
    assert res.exit_code == 2, res.output
    assert f"{p}: " in res.output and words in res.output, res.output
    assert "Traceback" not in res.output and not (tmp_path / "out.toml").exists()


def test_truncated_json_and_nan(tmp_path: Path):
    p = tmp_path / "cut.plan"
    p.write_text(PLAN.read_text()[:700])
    with pytest.raises(ImportRefused, match="not valid JSON .*truncated"):
        import_file(p)
    p.write_text(PLAN.read_text().replace('"hoverSpeed": 0.8', '"hoverSpeed": NaN'))
    with pytest.raises(ImportRefused, match="NaN is not a number"):
        import_file(p)
    w = tmp_path / "nan.waypoints"
    w.write_text(WPL.read_text().replace("47.397772\t8.545594", "nan\t8.545594"))
    with pytest.raises(ImportRefused, match="item 2: NaN in latitude"):
        import_file(w)


def test_skip_unsupported_warns_per_item(tmp_path: Path):
    def edit(d: dict) -> None:
        items = d["mission"]["items"]
        items.insert(2, {"type": "SimpleItem", "command": 206, "frame": 2, "doJumpId": 9,
                         "autoContinue": True, "params": [5, 0, 1, 0, 0, 0, 0]})
        items.insert(4, {"type": "SimpleItem", "command": 177, "frame": 2, "doJumpId": 10,
                         "autoContinue": True, "params": [1, 2, 0, 0, 0, 0, 0]})

    p = _plan_with(tmp_path, edit)
    with pytest.raises(ImportRefused, match="item 3: DO_SET_CAM_TRIGG_DIST"):
        import_file(p)
    text, warnings = import_file(p, skip_unsupported=True)
    assert len(warnings) == 2 and "item 3: skipped" in warnings[0] and "DO_JUMP" in warnings[1]
    assert _doc(text)["trajectory"]["holds"] == [0.0, 1.0, 2.0, 0.0]


def test_origin_options_and_export_cli(tmp_path: Path):
    text, _ = import_file(PLAN, origin="first")
    assert _doc(text)["origin"] == {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}
    text, _ = import_file(PLAN, origin="47.3978,8.5456,490")
    assert _doc(text)["origin"]["alt"] == 490.0
    with pytest.raises(ImportRefused, match="--origin"):
        import_file(PLAN, origin="here")
    toml = tmp_path / "m.toml"
    toml.write_text(import_file(PLAN)[0])
    res = CliRunner().invoke(app, ["export", str(toml), "-o", str(tmp_path / "m.plan")])
    assert res.exit_code == 0, res.output
    doc = json.loads((tmp_path / "m.plan").read_text())
    # the loiter comes back as a waypoint with its hold
    assert [i["command"] for i in doc["mission"]["items"]] == [22, 16, 178, 16, 16, 20]
    local = Path(__file__).parents[2] / "missions" / "waypoints.toml"
    res = CliRunner().invoke(app, ["export", str(local), "-o", str(tmp_path / "w.plan")])
    assert res.exit_code == 2 and "needs --origin" in res.output
    res = CliRunner().invoke(app, ["export", str(local), "-o", str(tmp_path / "w.plan"),
                                   "--origin", "47.397742,8.545594,488"])
    assert res.exit_code == 0, res.output
