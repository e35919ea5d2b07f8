"""`gcs check`: plan and feasibility lines, exit codes, one-line reasons; the [plan] keys."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from gcs.cli import app
from gcs.mission import DEFAULT_CLEARANCE_MARGIN_M, MissionError, load_mission

DATA = Path(__file__).parent / "data"
MISSIONS = Path(__file__).parents[2] / "missions"


def check(*args: str):
    return CliRunner().invoke(app, ["check", *map(str, args)])


def test_check_clear_mission_prints_plan_and_feasibility_and_exits_0():
    res = check(MISSIONS / "circle.toml")
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert "Theorem 1" in out and "Lemma 1 bounds" in out  # today's lines stay
    for phase in ("takeoff", "transit", "tracking", "hold", "landing", "abort"):
        assert f"\n  {phase}" in out
    assert "feasibility:" in out and "yaw rate peak 0.314 rad/s" in out
    assert out.rstrip().endswith("mission valid")
    assert "WARNING" not in out and "ERROR" not in out


def test_check_refuses_look_at_on_the_path_with_one_line_reason():
    res = check(DATA / "look_at_on_path.toml")
    assert res.exit_code == 2
    (reason,) = res.stderr.strip().splitlines()
    assert reason.startswith("mission refused: feasibility: ")
    assert "yaw rate" in reason and "limit 1 rad/s" in reason
    assert "mission valid" not in res.stdout
    assert any(ln.startswith("ERROR: feasibility:") for ln in res.stdout.splitlines())


def test_check_refuses_a_blocked_take_off():
    res = check(DATA / "takeoff_under_low_obstacle.toml")
    assert res.exit_code == 2
    reason = res.stderr.strip()
    assert reason.startswith("mission refused: takeoff: ") and "'branch'" in reason
    assert "\n" not in reason


def test_strict_turns_warnings_into_errors():
    # the helix over a sphere: the landing is rerouted (a warning), so plain check passes
    res = check(DATA / "helix_over_sphere.toml")
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    assert any(ln.startswith("WARNING: landing:") and "'ball'" in ln for ln in lines)
    strict = check(DATA / "helix_over_sphere.toml", "--strict")
    assert strict.exit_code == 2
    reason = strict.stderr.strip()
    assert reason.startswith("mission refused (--strict: warnings are errors): landing: ")
    # a warning-free mission passes --strict
    assert check(DATA / "clear_obstacles.toml", "--strict").exit_code == 0


@pytest.mark.parametrize(
    "extra, key, words",
    [
        ("land_at = [25.0, 0.0]", "plan.land_at", "outside the geofence"),
        ("land_at = [1.0]", "plan.land_at", "at least 2"),
        ("land_at = [1.0, nan]", "plan.land_at", "finite"),
        ("clearance_margin = -0.1", "plan.clearance_margin", "greater than or equal to 0"),
        ("clearance_margin = \"big\"", "plan.clearance_margin", "number"),
    ],
)
def test_plan_keys_are_validated(tmp_path, extra, key, words):
    p = tmp_path / "m.toml"
    p.write_text((MISSIONS / "circle.toml").read_text() + extra + "\n")
    with pytest.raises(MissionError) as exc:
        load_mission(p)
    assert exc.value.key == key and words in exc.value.message
    res = check(p)
    assert res.exit_code == 2 and key in res.stderr and "\n" not in res.stderr.strip()


def test_plan_keys_reach_the_plan(tmp_path):
    m = load_mission(MISSIONS / "circle.toml")
    assert m.plan.land_at is None and m.plan.clearance_margin == DEFAULT_CLEARANCE_MARGIN_M
    p = tmp_path / "m.toml"
    p.write_text(
        (MISSIONS / "circle.toml").read_text() + "land_at = [1.0, -2.0]\nclearance_margin = 0.5\n"
    )
    m = load_mission(p)
    assert m.plan.land_at == (1.0, -2.0) and m.plan.clearance_margin == 0.5
    res = check(p)
    assert res.exit_code == 0, res.output
    assert "margin 0.50 m" in res.stdout and "land_at (1.00, -2.00)" in res.stdout
