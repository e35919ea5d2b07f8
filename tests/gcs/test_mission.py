"""Mission files: every bundled one loads; broken ones fail with one line naming the key."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from controller.nmpc_config import InfeasibleConstraint, NmpcConfig, Solver
from controller.obstacles import ObstacleShape
from gcs.cli import app
from gcs.mission import (
    DEFAULT_MISSION_R,
    STATION_KEYS,
    AbortAction,
    ControllerSection,
    MissionError,
    TrajectoryKind,
    load_mission,
    load_vehicle,
    parse_mission,
)

MISSIONS = sorted(Path(__file__).resolve().parents[2].joinpath("missions").glob("*.toml"))

GOOD = """
name = "t"
[trajectory]
type = "circle"
center = [0, 0, 1.5]
radius = 2.0
period = 20.0
[[obstacles]]
center = [2, 0, 1.5]
radius = 0.3
safety_radius = 0.8
"""


def test_bundled_missions_present():
    names = {p.stem for p in MISSIONS}
    assert {
        "hover",
        "line",
        "circle",
        "figure_eight",
        "helix",
        "waypoints",
        "paper_obstacle",
    } <= names


@pytest.mark.parametrize("path", MISSIONS, ids=lambda p: p.stem)
def test_bundled_mission_loads(path):
    m = load_mission(path)
    assert m.name == path.stem
    assert m.plan.track_duration_s > 0
    ref = m.reference.sample(0.0)
    assert np.all(np.isfinite(ref.eta))
    # every reference stays inside the mission's own geofence and altitude limit
    ts = np.linspace(0, m.plan.track_duration_s, 400)
    p = m.reference.sample_many(ts).eta[:, :3]
    assert np.all(p >= m.safety.geofence_min) and np.all(p <= m.safety.geofence_max)
    assert np.all(p[:, 2] <= m.safety.max_altitude)


def test_defaults_and_conversion():
    m = parse_mission(GOOD, "good.toml")
    assert m.controller.N == 20 and m.controller.delta == pytest.approx(0.05)
    np.testing.assert_allclose(np.diag(m.vehicle.model.S), [-2, -2, -3, -5])
    assert m.obstacles[0].safety_radius == pytest.approx(0.8)
    assert m.plan.track_duration_s == pytest.approx(20.0)  # one lap by default
    assert m.controller.constraint_near_obstacles == "release"
    assert m.controller.infeasible_constraint == "relax"
    paper = parse_mission(
        GOOD + '\n[controller]\nconstraint_near_obstacles = "enforce"\n'
        'infeasible_constraint = "fallback"\n', "paper.toml",
    )
    assert paper.controller.constraint_near_obstacles == "enforce"
    assert paper.controller.infeasible_constraint == "fallback"
    assert m.controller.obstacle_margin == 0.0
    widened = parse_mission(GOOD + "\n[controller]\nobstacle_margin = 0.12\n", "m.toml")
    assert widened.controller.obstacle_margin == 0.12


BROKEN = [
    ("name = 't'\n[trajectory\n", "", "invalid TOML"),
    ("bogus = 1\n" + GOOD, "bogus", "unknown key"),
    (
        GOOD.replace("radius = 2.0", "radius = 2.0\nradiuss = 1"),
        "trajectory.radiuss",
        "unknown key",
    ),
    (GOOD.replace("radius = 0.3", "radius = -0.3"), "obstacles[0].radius", "greater than 0"),
    (GOOD.replace("center = [2, 0, 1.5]", "center = [2, 0]"), "obstacles[0].center", "at least 3"),
    (GOOD.replace("radius = 2.0", 'radius = "big"'), "trajectory.radius", "valid number"),
    (GOOD.replace("safety_radius = 0.8", "safety_radius = 0.1"), "obstacles[0]", "safety_radius"),
    (GOOD + "\n[vehicle]\nu_max = 0\n", "vehicle.u_max", "> 0"),
    (GOOD + "\n[vehicle]\nu_max = [1, 1, -1, 1]\n", "vehicle.u_max", "> 0"),
    (GOOD + "\n[controller]\nQ = [1, 1, 1, 1, 1, 1, 1, -1]\n", "controller.Q", "positive"),
    (GOOD + "\n[controller]\nR = [1, 1, 0, 1]\n", "controller.R", "positive definite"),
    (GOOD + "\n[controller]\nR = 0\n", "controller.R", "positive"),
    (GOOD + "\n[controller]\nhorizon = 0\n", "controller.horizon", "greater than or equal to 1"),
    (GOOD + '\n[controller]\ninfeasible_constraint = "skip"\n',
     "controller.infeasible_constraint", "Input should be"),
    (GOOD + '\n[controller]\nconstraint_near_obstacles = "off"\n',
     "controller.constraint_near_obstacles", "Input should be"),
    (GOOD + "\n[controller]\ndelta = 0.05\ndeadline_ms = 80\n", "controller", "deadline_ms"),
    (GOOD + "\n[controller]\nobstacle_margin = -0.1\n", "controller.obstacle_margin",
     "greater than or equal to 0"),
    (GOOD + "\n[plan]\nduration = 0.01\n", "plan.duration", "shorter than delta"),
    (GOOD.replace('type = "circle"', 'type = "spiral"'), "trajectory.type",
     "Input should be 'hover', 'line', 'circle', 'figure_eight', 'helix', 'waypoints' or 'route'"
     " (got 'spiral')"),
    (GOOD.replace('type = "circle"\n', ""), "trajectory.type", "Field required"),
    (GOOD.replace("period = 20.0", ""), "trajectory", "type 'circle' needs period"),
    (GOOD.replace("period = 20.0\n", "").replace("radius = 2.0\n", ""), "trajectory",
     "type 'circle' needs radius, period"),
    # a key of another kind is an unknown key of this one, named with its kind
    (GOOD.replace("period = 20.0", "period = 20.0\nclimb_rate = 0.1"), "trajectory.climb_rate",
     "unknown key for type 'circle'"),
    ("name = 't'\n[trajectory]\ntype = 'hover'\nposition = [0, 0, 1]\nradius = 2\n",
     "trajectory.radius", "unknown key for type 'hover'"),
    ("name = 't'\n[trajectory]\ntype = 'route'\npoints = [[0, 0, 1], [1, 0, 1], [1, 1, 1]]\n"
     "max_speed = 1\nholds = [0, 1]\n", "trajectory", "holds needs 3 entries for 3 points"),
    (GOOD.replace("period = 20.0", "period = 20.0\nyaw = { mode = 'nose' }"),
     "trajectory.yaw.mode", "Input should be 'fixed', 'tangent' or 'look_at' (got 'nose')"),
    (GOOD.replace("radius = 0.3", "radius = 0.3\nshape = 'cube'"), "obstacles[0].shape",
     "Input should be 'sphere' or 'cylinder' (got 'cube')"),
    (GOOD + '\n[controller]\nsolver = "acados"\n', "controller.solver",
     "Input should be 'fast' or 'ipopt' (got 'acados')"),
    (GOOD + '\n[safety]\nabort_action = "rtl"\n', "safety.abort_action",
     "Input should be 'hold' or 'land' (got 'rtl')"),
    (GOOD + '\n[plan]\ngovernor_measure = "lead"\n', "plan.governor_measure",
     "Input should be 'lag' or 'error' (got 'lead')"),
    (
        GOOD + "\n[safety]\ngeofence_min = [0, 0, 0]\ngeofence_max = [0, 1, 1]\n",
        "safety",
        "geofence_min",
    ),
    (GOOD + "\n[vehicle]\ntau = [0.5, 0.5, 0, 0.2]\n", "vehicle.tau", "> 0"),
    (GOOD.replace('name = "t"', 'name = "bad name!"'), "name", "pattern"),
    ("[trajectory]\ntype='hover'\nposition=[0,0,1]\n", "name", "Field required"),
]


@pytest.mark.parametrize("text,key,words", BROKEN)
def test_broken_mission_names_the_key(text, key, words):
    with pytest.raises(MissionError) as info:
        parse_mission(text, "broken.toml")
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("broken.toml: ")
    assert info.value.key == key, msg
    assert words in msg, msg


def test_unreadable_file(tmp_path):
    with pytest.raises(MissionError, match="nope.toml: cannot read: no such file$"):
        load_mission(tmp_path / "nope.toml")
    (tmp_path / "bin.toml").write_bytes(b"name = \xff\n")
    with pytest.raises(MissionError, match="cannot read: not a UTF-8 text file"):
        load_mission(tmp_path / "bin.toml")


def test_named_options_are_enums_with_the_file_strings():
    m = parse_mission(
        GOOD + '\n[controller]\nsolver = "ipopt"\n[safety]\nabort_action = "hold"\n', "e.toml"
    )
    assert m.controller.solver is Solver.IPOPT and m.controller.solver == "ipopt"
    assert m.trajectory_type is TrajectoryKind.CIRCLE and f"{m.trajectory_type}" == "circle"
    assert m.safety.abort_action is AbortAction.HOLD
    assert m.obstacles[0].shape is ObstacleShape.SPHERE
    assert json.dumps([m.controller.solver, m.trajectory_type]) == '["ipopt", "circle"]'


def test_every_controller_key_maps_onto_nmpc_config():
    config_fields = {f.name for f in dataclasses.fields(NmpcConfig)}
    renamed = {"horizon": "N", "alpha1": "gains", "alpha2": "gains", "deadline_ms": "deadline_s"}
    for key in ControllerSection.model_fields:
        if key in STATION_KEYS:
            assert key not in config_fields
        else:
            assert renamed.get(key, key) in config_fields, key
    cfg = parse_mission(
        GOOD + "\n[controller]\nhorizon = 7\nalpha1 = 2.0\ndeadline_ms = 20\n"
        'Q = 2.0\nR = [1, 2, 3, 4]\nrk4_substeps = 3\ninfeasible_constraint = "fallback"\n',
        "c.toml",
    ).controller
    assert (cfg.N, cfg.gains.alpha1, cfg.gains.alpha2, cfg.deadline_s) == (7, 2.0, 1.0, 0.02)
    assert cfg.Q == (2.0,) * 8 == cfg.Q_terminal and cfg.R == (1.0, 2.0, 3.0, 4.0)
    assert cfg.rk4_substeps == 3 and cfg.infeasible_constraint is InfeasibleConstraint.FALLBACK
    # the one default that differs from the controller's: the input weight (docs/sitl.md)
    assert parse_mission(GOOD, "d.toml").controller == NmpcConfig(R=DEFAULT_MISSION_R)


def test_load_vehicle_only(tmp_path):
    p = tmp_path / "v.toml"
    p.write_text("[vehicle]\nS = [-1, -1, -2, -3]\nF = [1, 1, 2, 3]\nu_max = 2\n")
    v = load_vehicle(p)
    np.testing.assert_allclose(v.model.u_max, [2, 2, 2, 2])
    p.write_text("[vehicle]\nS = [-1, -1, -2, -3]\n")
    with pytest.raises(MissionError, match="both S and F"):
        load_vehicle(p)


def test_gcs_check_cli(tmp_path):
    runner = CliRunner()
    ok = runner.invoke(app, ["check", str(MISSIONS[0])])
    assert ok.exit_code == 0, ok.output
    assert "Theorem 1" in ok.output
    bad = tmp_path / "bad.toml"
    bad.write_text(GOOD.replace("radius = 0.3", "radius = -0.3"))
    res = runner.invoke(app, ["check", str(bad)])
    assert res.exit_code == 2
    assert "obstacles[0].radius" in res.output
    widened = tmp_path / "widened.toml"
    widened.write_text(GOOD + "\n[controller]\nobstacle_margin = 0.12\n")
    res = runner.invoke(app, ["check", str(widened)])
    assert "every r_s widened by obstacle_margin 0.12 m" in " ".join(res.output.split())


@pytest.mark.parametrize(
    ("name", "content", "says"),
    [
        ("missing.toml", None, "no such file"),
        ("binary.toml", b"\x7fELF\x02\x01\x01\x00\xd0\xff", "not a UTF-8 text file"),
        ("notoml.toml", b'name = "x"\n[trajectory\n', "invalid TOML"),
        ("adir", "dir", "is a directory"),
    ],
)
def test_gcs_check_unreadable_files_are_one_line_exit_2(tmp_path, name, content, says):
    path = tmp_path / name
    if content == "dir":
        path.mkdir()
    elif content is not None:
        path.write_bytes(content)
    res = CliRunner().invoke(app, ["check", str(path)])
    assert res.exit_code == 2
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, res.stderr
    assert str(path) in lines[0] and says in lines[0], lines[0]
    assert "Errno" not in lines[0]
