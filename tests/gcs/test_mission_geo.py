"""Geographic missions: [origin], geographic points, [[fences]], [[rally]], the route
trajectory, the plan's fence check and the safety monitor's hold before a fence."""

from __future__ import annotations

import numpy as np
import pytest

from controller.fences import FenceKind
from controller.geodetic import GeoPoint, geo_to_enu
from controller.legs import Legs
from gcs.geo_origin import describe_origin
from gcs.mission import MissionError, parse_mission
from gcs.plan import plan_report
from gcs.safety import Limits, SafetyMonitor

HOME = GeoPoint(47.397742, 8.545594, 488.0)
ORIGIN = '[origin]\nlat = 47.397742\nlon = 8.545594\nalt = 488.0\n'


def _mission(body: str, head: str = ORIGIN, **kw) -> object:
    return parse_mission(f'name = "geo"\n{head}\n{body}', "geo.toml", **kw)


ROUTE = '''
[trajectory]
type = "route"
points = [[0.0, 0.0, 1.5], {lat = 47.39778, lon = 8.54563, alt = 2.0},
          {lat = 47.39778, lon = 8.54559, amsl = 490.5}]
max_speed = 0.8
holds = [0, 2, 0]
'''


def test_geographic_points_are_projected_relative_or_amsl():
    m = _mission(ROUTE)
    pts = m.reference.path.points
    assert np.allclose(pts[1], geo_to_enu(HOME, 47.39778, 8.54563, 490.0))
    assert np.allclose(pts[2], geo_to_enu(HOME, 47.39778, 8.54559, 490.5))
    assert m.origin == HOME and m.origin_source == "explicit"
    lines = describe_origin(m)
    assert "47.3977420" in lines[0] and "local extent" in lines[1]


def test_local_missions_keep_working_without_origin():
    m = _mission('[trajectory]\ntype = "hover"\nposition = [0, 0, 1.5]\n'
                 '[plan]\nduration = 2\n', head="")
    assert m.origin is None and m.origin_source is None
    assert "none" in describe_origin(m)[0]


@pytest.mark.parametrize("body,origin,key,words", [
    (ROUTE, "", "trajectory.points[1]", "needs an [origin]"),
    (ROUTE, '[origin]\nsource = "home_position"\n', "trajectory.points[1]", "home_position"),
    (ROUTE.replace("47.39778, lon = 8.54563", "-47.39778, lon = 8.54563"), ORIGIN,
     "trajectory.points[1]", "km from the origin"),
    (ROUTE.replace("47.39778, lon = 8.54563", "97.0, lon = 8.54563"), ORIGIN,
     "trajectory.points[1]", "latitude 97.0"),
    (ROUTE.replace("alt = 2.0", "alt = 2.0, amsl = 3.0"), ORIGIN, "trajectory.points[1]",
     "exactly one of alt"),
    (ROUTE, '[origin]\nlat = 47.0\nlon = 8.0\n', "origin", "alt"),
    (ROUTE + '[[fences]]\nkind = "inclusion"\npolygon = [[0,0],[10,10],[10,0],[0,10]]\n',
     ORIGIN, "fences[0]", "intersects itself"),
    (ROUTE + '[[fences]]\nkind = "inclusion"\ncenter = [0, 0]\n', ORIGIN, "fences[0]",
     "radius"),
])
def test_bad_geographic_input_names_the_key(body: str, origin: str, key: str, words: str):
    with pytest.raises(MissionError) as ei:
        _mission(body, origin)
    assert ei.value.key.startswith(key) and words in ei.value.message, str(ei.value)


def test_vehicle_origin_resolves_with_the_given_origin():
    m = _mission(ROUTE, '[origin]\nsource = "home_position"\n', origin=HOME)
    assert m.origin == HOME and m.origin_source == "home_position"
    assert np.allclose(m.reference.path.points[1], geo_to_enu(HOME, 47.39778, 8.54563, 490.0))


def test_route_stops_on_every_point_and_holds():
    legs = Legs([[0, 0, 1], [3, 0, 1], [3, 4, 2]], [0.5, 1.0], [0.0, 2.0, 1.0])
    (a0, a1), (b0, b1) = legs.leg_times()
    assert a0 == 0.0 and b0 == pytest.approx(a1 + 2.0)
    assert legs.duration == pytest.approx(b1 + 1.0)
    s = legs.evaluate(np.array([a1, a1 + 1.0, b0, b1, legs.duration + 5]))
    assert np.allclose(s.p[0], [3, 0, 1]) and np.allclose(s.p[1], [3, 0, 1])
    assert np.allclose(s.p[3], [3, 4, 2]) and np.allclose(s.p[4], [3, 4, 2])
    assert np.allclose(s.v, 0.0, atol=1e-12)
    ts = np.linspace(0, legs.duration, 4001)
    v = np.linalg.norm(legs.evaluate(ts).v, axis=1)
    assert v[ts < a1].max() == pytest.approx(0.5, rel=1e-3)
    assert v[(ts > b0) & (ts < b1)].max() == pytest.approx(1.0, rel=1e-3)


FENCED = ROUTE + '''
[[fences]]
name = "field"
kind = "inclusion"
polygon = [{lat = 47.3976, lon = 8.5454}, {lat = 47.3980, lon = 8.5454},
           {lat = 47.3980, lon = 8.5459}, {lat = 47.3976, lon = 8.5459}]
[[fences]]
name = "tower"
kind = "exclusion"
center = [CX, CY]
radius = 1.0
[[rally]]
point = {lat = 47.39776, lon = 8.54560, alt = 0}
'''


def test_plan_refuses_a_leg_through_an_exclusion_fence():
    m = _mission(FENCED.replace("CX", "1.3").replace("CY", "2.1"))
    rep = plan_report(m)
    assert rep.refused()
    assert "leg 1 (point 0 -> 1) crosses exclusion circle" in rep.reason()
    assert "m beyond its boundary" in rep.reason()


def test_plan_refuses_a_leg_whose_stop_would_end_inside_the_fence_margin():
    m = _mission(FENCED.replace("CX", "2.9").replace("CY", "2.1"))
    rep = plan_report(m)
    assert rep.refused() and "the safety monitor would hold there" in rep.reason()


def test_plan_accepts_a_clear_fenced_mission_and_keeps_rally_points():
    m = _mission(FENCED.replace("CX", "-3.0").replace("CY", "3.0"))
    assert [f.kind for f in m.safety.fences] == [FenceKind.INCLUSION, FenceKind.EXCLUSION]
    assert len(m.rally) == 1
    assert not plan_report(m).refused(), plan_report(m).reason()


def test_monitor_holds_before_the_fence_not_when_moving_away():
    m = _mission(FENCED.replace("CX", "10.0").replace("CY", "0.0"))
    lim = Limits.from_mission(m.safety, m.vehicle.model.u_max)
    assert lim.stop_time_s > 0.5  # tau 0.5 s + 2 delta + hold latency
    mon = SafetyMonitor(lim)
    # 2.5 m from the tower's edge flying east at 1 m/s at it (yaw 0 = east): stop point
    # 0.8 m ahead, 1.7 m from it: fine; at 1.0 m from it the stop would end inside 0.5 m
    ok = mon.check_limits(np.array([6.5, 0, 2, 0, 1.0, 0, 0, 0]), None, 0.0)
    assert not [e for e in ok if e.kind == "fence"]
    ev = mon.check_limits(np.array([8.0, 0, 2, 0, 1.0, 0, 0, 0]), None, 0.0)
    assert [e.kind for e in ev] == ["fence"] and ev[0].action == "hold"
    away = mon.check_limits(np.array([8.0, 0, 2, np.pi, 1.0, 0, 0, 0]), None, 0.0)
    assert not [e for e in away if e.kind == "fence"]
    dec = mon.gate(np.zeros(4), x=np.array([8.0, 0, 2, 0, 1.0, 0, 0, 0]), ref_eta=None,
                   t=0.0, age_vehicle_s=0.0, age_wall_s=0.0)
    assert dec.action == "hold" and dec.send
