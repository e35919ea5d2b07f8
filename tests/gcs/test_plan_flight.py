"""The whole-flight plan of missions, checked against geometry computed here by hand or by
dense sampling of the obstacles' own surface distance (not against the planner's numbers)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gcs.mission import load_mission, parse_mission
from gcs.plan import landing_route, plan_report

DATA = Path(__file__).parent / "data"
MISSIONS = sorted((Path(__file__).parents[2] / "missions").glob("*.toml"))


def sampled_min(points: np.ndarray, ob, per_m: int = 2000) -> float:
    out = math.inf
    pts = np.atleast_2d(points)
    if pts.shape[0] == 1:
        return float(ob.clearance(pts[0]))
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        n = max(2, int(np.linalg.norm(b - a) * per_m) + 2)
        s = np.linspace(0.0, 1.0, n)[:, None]
        out = min(out, float(np.min(ob.clearance(a + s * (b - a)))))
    return out


def test_helix_ending_over_a_sphere_reroutes_the_landing():
    m = load_mission(DATA / "helix_over_sphere.toml")
    rep = plan_report(m)
    ball = m.obstacles[0]
    # the helix ends at phase 3 pi: (-1.5 - 1.5, 0, 1 + 0.1 * 22.5)
    end = np.array([-3.0, 0.0, 3.25])
    np.testing.assert_allclose(m.reference.sample(m.plan.track_duration_s).eta[:3], end, atol=1e-9)
    land = rep.phase("landing")
    assert land is not None and land.blocked and land.rerouted
    hit = land.worst
    # straight down from (-3, 0, 3.25) passes through the centre (-3, 0, 0.6): clearance -radius
    assert hit.obstacle == "ball"
    assert hit.clearance_m == pytest.approx(-0.5, abs=1e-9)
    assert hit.point == pytest.approx((-3.0, 0.0, 0.6))
    assert hit.t == pytest.approx((3.25 - 0.6) / m.vehicle.land_speed)
    # the planned landing is clear by the margin all the way to the ground
    seg = rep.segment("landing")
    assert seg is not None
    np.testing.assert_allclose(seg.p[0], end, atol=1e-9)
    assert seg.p[-1][2] == 0.0
    assert sampled_min(seg.p, ball) >= m.plan.clearance_margin - 1e-9
    assert np.all(np.diff(seg.t) >= 0)
    # the tracking itself stays clear: dense sampling of the reference agrees with the plan
    ts = np.linspace(0.0, m.plan.track_duration_s, 45001)
    track_min = float(np.min(ball.clearance(m.reference.sample_many(ts).eta[:, :3])))
    assert rep.phase("tracking").worst.clearance_m == pytest.approx(track_min, abs=1e-3)
    assert track_min > m.plan.clearance_margin
    # one warning line naming phase, obstacle and the distance; no error
    assert not rep.errors
    (w,) = [w for w in rep.warnings if w.startswith("WARNING: landing:")]
    assert "'ball'" in w and "0.50 m inside" in w


def test_helix_over_sphere_with_the_named_spot_under_it_is_refused(tmp_path):
    text = (DATA / "helix_over_sphere.toml").read_text()
    p = tmp_path / "m.toml"
    p.write_text(text.replace("\nland = true", "\nland = true\nland_at = [-3.2, 0.1]"))
    rep = plan_report(load_mission(p))
    assert rep.refused()
    assert rep.reason().startswith("landing:")
    assert "'ball'" in rep.reason() and "land_at" in rep.reason()
    # a named spot in the clear: flown at the hold altitude, then straight down; no finding
    p.write_text(text.replace("\nland = true", "\nland = true\nland_at = [0.0, 0.0]"))
    m = load_mission(p)
    rep = plan_report(m)
    assert not rep.errors and not [w for w in rep.warnings if "landing" in w]
    seg = rep.segment("landing")
    np.testing.assert_allclose(seg.p, [[-3, 0, 3.25], [0, 0, 3.25], [0, 0, 0]], atol=1e-9)
    assert sampled_min(seg.p, m.obstacles[0]) >= 0.3


def test_takeoff_under_an_obstacle_is_detected_and_flown_around():
    m = load_mission(DATA / "takeoff_under_obstacle.toml")
    rep = plan_report(m)
    lamp = m.obstacles[0]
    to = rep.phase("takeoff")
    assert to.blocked and to.rerouted
    # the column above home goes through the lamp's centre (0, 0, 1.9): clearance -0.4 at 1.9 s
    assert to.worst.obstacle == "lamp"
    assert to.worst.clearance_m == pytest.approx(-0.4)
    assert to.worst.t == pytest.approx(1.9 / m.vehicle.takeoff_speed)
    # the shortened climb stays below the lamp's bottom minus the margin: 1.9 - 0.4 - 0.3
    climb = rep.segment("takeoff")
    assert climb.p[-1][2] <= 1.2 + 1e-9
    assert sampled_min(climb.p, lamp) >= 0.3 - 1e-9
    # the transit leaves from there and reaches the reference's start, clear
    tr = rep.segment("transit")
    np.testing.assert_allclose(tr.p[0], climb.p[-1])
    np.testing.assert_allclose(tr.p[-1], m.reference.sample(0.0).eta[:3])
    assert sampled_min(tr.p, lamp) >= 0.3 - 1e-9
    assert not rep.errors
    assert any(w.startswith("WARNING: takeoff:") and "'lamp'" in w for w in rep.warnings)


def test_takeoff_under_a_low_obstacle_is_refused():
    rep = plan_report(load_mission(DATA / "takeoff_under_low_obstacle.toml"))
    assert rep.refused()
    r = rep.reason()
    assert r.startswith("takeoff:") and "'branch'" in r and "0.50 m inside" in r
    # the column is free up to the bottom minus the margin: 1.1 - 0.5 - 0.3 = 0.3 m
    assert "0.30 m" in r


def test_clear_mission_with_obstacles_passes_with_hand_computed_clearance():
    m = load_mission(DATA / "clear_obstacles.toml")
    rep = plan_report(m)
    assert not rep.errors and not rep.warnings
    # a 2 m circle around a 0.5 m pole on its axis: 1.5 m all the way; the ball 4 m from the
    # circle's centre: 4 - 2 - 0.5 = 1.5 m at (-2, 2, 1.5)
    tr = rep.phase("tracking")
    by = {h.obstacle: h for h in tr.hits}
    assert by["pole"].clearance_m == pytest.approx(1.5, abs=1e-5)  # chord sag of the polyline
    assert by["ball"].clearance_m == pytest.approx(1.5, abs=1e-6)
    assert by["ball"].point == pytest.approx((-2.0, 2.0, 1.5), abs=1e-3)
    assert by["ball"].t == pytest.approx(5.0, abs=0.01)
    # take-off column at home: 2 m from the pole's axis
    assert rep.phase("takeoff").worst.clearance_m == pytest.approx(1.5)


@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_bundled_missions_plan_and_feasibility_have_no_error(path):
    rep = plan_report(load_mission(path))
    assert not rep.errors, rep.errors
    assert not rep.warnings, rep.warnings


def test_look_at_on_the_path_is_refused():
    m = load_mission(DATA / "look_at_on_path.toml")
    rep = plan_report(m)
    assert rep.refused()
    r = rep.reason()
    assert r.startswith("feasibility:") and "yaw rate" in r and "limit 1 rad/s" in r
    # the worst yaw rate is where the circle passes the point, half a lap in (t = 10 s)
    yaw = next(d for d in rep.feasibility.demands if d.quantity == "yaw rate")
    assert yaw.t == pytest.approx(10.0, abs=0.05)
    assert yaw.peak > 3 * m.vehicle.model.u_max[3]


GEOFENCED = """
name = "fence"
[trajectory]
type = "line"
start = [0.0, 0.0, 1.5]
end = [6.0, 0.0, 1.5]
max_speed = 0.5
yaw = { mode = "fixed", yaw_deg = 0.0 }
[safety]
geofence_min = [-5.0, -5.0, -0.5]
geofence_max = [5.0, 5.0, 4.0]
max_altitude = 4.0
"""


def test_reference_leaving_the_geofence_is_refused():
    rep = plan_report(parse_mission(GEOFENCED))
    errs = [e for e in rep.errors if e.startswith("ERROR: tracking:")]
    assert errs and "1.00 m beyond x max" in errs[0]
    # and a take-off above the altitude limit
    rep = plan_report(parse_mission(GEOFENCED.replace("end = [6.0", "end = [4.0") + (
        "[vehicle]\ntakeoff_altitude = 4.5\n")))
    assert any(e.startswith("ERROR: takeoff:") and "ceiling" in e for e in rep.errors)


THROUGH = """
name = "through"
[trajectory]
type = "line"
start = [0.0, 0.0, 1.5]
end = [4.0, 0.0, 1.5]
max_speed = 0.5
yaw = { mode = "fixed", yaw_deg = 0.0 }
[[obstacles]]
name = "post"
center = [2.0, 0.0, 1.5]
radius = 0.3
safety_radius = 0.8
"""


def test_reference_through_an_obstacle_is_judged_on_the_predicted_flight():
    # the post 0.1 m off the line: the NMPC's obstacle cost flies around it; the prediction
    # (sampled densely here) keeps the margin, so the plan passes
    off_axis = parse_mission(THROUGH.replace("[2.0, 0.0, 1.5]", "[2.0, 0.1, 1.5]"))
    rep = plan_report(off_axis)
    assert not rep.errors and not rep.warnings
    tr = rep.phase("tracking")
    assert tr.worst.clearance_m < 0  # the reference itself goes through the post
    post = off_axis.obstacles[0]
    assert sampled_min(tr.predicted.p, post) >= 0.3
    assert "steers around" in tr.note
    # the post centred on the line: the potential field has no sideways gradient there and
    # the predicted flight goes straight through: refused, naming phase, obstacle, distance
    rep = plan_report(parse_mission(THROUGH))
    assert rep.refused()
    r = rep.reason()
    assert r.startswith("tracking:") and "'post'" in r and "the predicted flight passes" in r
    pred = rep.phase("tracking").predicted
    assert sampled_min(pred.p, post) < 0
    # obstacle cost off, or r_s not covering the margin: refused without a prediction
    off = plan_report(parse_mission(THROUGH + "[controller]\nobstacle_cost = false\n"))
    assert off.refused() and off.reason().startswith("tracking:") and "cost is off" in off.reason()
    small = THROUGH.replace("safety_radius = 0.8", "safety_radius = 0.4")
    small = plan_report(parse_mission(small))
    assert small.refused() and "r_s 0.40 m" in small.reason()


def test_paper_obstacle_with_the_constraint_as_written_is_refused(tmp_path):
    # the study's finding: (1d) enforced near the obstacle fights the avoidance and the
    # vehicle enters the obstacle; the defaults ("release") fly around it
    text = (Path(__file__).parents[2] / "missions" / "paper_obstacle.toml").read_text()
    ok = plan_report(parse_mission(text))
    assert not ok.errors and not ok.warnings
    m = parse_mission(text.replace(
        "stability_constraint = true",
        'stability_constraint = true\nconstraint_near_obstacles = "enforce"',
    ))
    rep = plan_report(m)
    assert rep.refused() and rep.reason().startswith("tracking:") and "'pole-top'" in rep.reason()
    assert sampled_min(rep.phase("tracking").predicted.p, m.obstacles[0]) < 0


def test_hold_inside_an_obstacle_is_refused():
    text = THROUGH.replace('center = [2.0, 0.0, 1.5]', 'center = [4.0, 0.1, 1.5]')
    rep = plan_report(parse_mission(text))
    assert any(e.startswith("ERROR: hold:") and "'post'" in e for e in rep.errors)


DETOUR = """
name = "detour"
[trajectory]
type = "hover"
position = [4.0, 0.0, 1.5]
yaw = { mode = "fixed", yaw_deg = 0.0 }
[plan]
duration = 5.0
[[obstacles]]
name = "tree"
shape = "cylinder"
center = [2.0, 0.0, 0.0]
radius = 0.5
safety_radius = 0.8
"""


def test_transit_onto_a_distant_reference_detours_around_a_pole():
    m = parse_mission(DETOUR)
    rep = plan_report(m)
    tr = rep.phase("transit")
    # today's engine converges straight from (0, 0, 1.5) to (4, 0, 1.5): through the tree
    assert tr.blocked and tr.rerouted
    assert tr.worst.obstacle == "tree" and tr.worst.clearance_m == pytest.approx(-0.5, abs=0.02)
    seg = rep.segment("transit")
    np.testing.assert_allclose(seg.p[0], [0, 0, 1.5])
    np.testing.assert_allclose(seg.p[-1], [4, 0, 1.5])
    assert sampled_min(seg.p, m.obstacles[0]) >= 0.3 - 1e-9
    assert not rep.errors
    # without the tree the modelled convergence is clear and ends on the reference
    clear = plan_report(parse_mission(DETOUR.split("[[obstacles]]")[0]))
    seg = clear.segment("transit")
    assert not clear.phase("transit").rerouted
    assert np.linalg.norm(seg.p[-1] - [4, 0, 1.5]) < 0.1


def test_abort_next_to_an_obstacle_lands_clear():
    m = load_mission(DATA / "helix_over_sphere.toml")
    ball = m.obstacles[0]
    rep = plan_report(m)
    ab = rep.phase("abort")
    assert ab.blocked and "a clear landing route was found from each" in ab.note
    # Hold right above the ball (0.2 m above its top, inside the margin): the way down
    # moves away first and never gets closer, then lands clear
    start = np.array([-3.0, 0.0, 0.6 + 0.5 + 0.2])
    r = landing_route(m, start)
    assert r is not None and r.moved
    assert sampled_min(r.waypoints, ball) >= 0.2 - 1e-9
    assert ball.clearance(np.array([*r.spot, 0.0])) >= 0.3


def test_prediction_falls_back_to_the_auxiliary_law_if_the_nmpc_cannot_be_built(monkeypatch):
    import controller.nmpc

    def broken(*_a, **_k):
        raise RuntimeError("no compiler")

    monkeypatch.setattr(controller.nmpc, "NmpcController", broken)
    m = parse_mission(DETOUR.split("[[obstacles]]")[0])
    rep = plan_report(m)
    tr = rep.phase("transit")
    assert "the NMPC could not be built (no compiler)" in tr.nominal.how
    # saturate(h(x)) still converges: within the tolerance of the hover point, after at
    # least the 4 m at u_max = 1 m/s it needs
    assert np.linalg.norm(tr.nominal.p[-1] - [4.0, 0.0, 1.5]) < 0.1
    assert tr.nominal.duration_s >= 4.0
