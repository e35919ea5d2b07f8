"""Fleet files: validation with key paths, local frames, reference separation, gcs check."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs.fleet import is_fleet_document, load_fleet, pairwise_min, parse_fleet, reference_separation
from gcs.mission import MissionError

ROOT = Path(__file__).resolve().parents[2]
FLEETS = ROOT / "fleets"

TWO = """
name = "two"
[fleet]
min_separation = 1.0
[[vehicles]]
name = "a"
home = [-3.0, 1.0, 0.0]
[vehicles.trajectory]
type = "line"
start = [-3.0, 1.0, 1.5]
end = [3.0, 1.0, 1.5]
duration = 10.0
[[vehicles]]
name = "b"
home = [3.0, -1.0, 0.0]
[vehicles.trajectory]
type = "line"
start = [3.0, -1.0, 1.5]
end = [-3.0, -1.0, 1.5]
duration = 10.0
[[obstacles]]
center = [0.0, 4.0, 1.0]
radius = 0.3
safety_radius = 0.8
"""


def _err(text: str) -> str:
    with pytest.raises(MissionError) as info:
        parse_fleet(text, "f.toml")
    return str(info.value)


def test_inline_vehicle_is_flown_in_its_local_frame() -> None:
    fleet = parse_fleet(TWO, "two.toml")
    a, b = fleet.vehicles
    assert (a.sysid, b.sysid) == (1, 2)
    # the reference starts above home: local (0, 0, 1.5)
    np.testing.assert_allclose(a.mission.reference.sample(0.0).eta[:3], [0.0, 0.0, 1.5])
    np.testing.assert_allclose(b.mission.reference.sample(10.0).eta[:3], [-6.0, 0.0, 1.5])
    # the shared obstacle is in each local frame
    np.testing.assert_allclose(a.mission.obstacles[0].center, [3.0, 3.0, 1.0])
    np.testing.assert_allclose(b.mission.obstacles[0].center, [-3.0, 5.0, 1.0])
    # the default geofence is the shared frame's, translated
    np.testing.assert_allclose(a.mission.safety.geofence_min, [-17.0, -21.0, -0.5])
    # back to the shared frame
    np.testing.assert_allclose(a.to_shared(np.array([0.0, 0.0, 1.5])), [-3.0, 1.0, 1.5])
    np.testing.assert_allclose(a.to_local(np.array([-3.0, 1.0, 1.5])), [0.0, 0.0, 1.5])


def test_reference_separation_matches_the_geometry() -> None:
    # two parallel lines 2 m apart, opposite directions, same timing: closest at mid-time
    (ap,) = reference_separation(parse_fleet(TWO, "two.toml"))
    assert ap.key == "a-b"
    assert ap.min_m == pytest.approx(2.0, abs=1e-6)
    assert ap.t_s == pytest.approx(5.0, abs=0.011)
    np.testing.assert_allclose(ap.pos_a, [0.0, 1.0, 1.5], atol=0.01)


def test_a_vehicle_holds_at_its_end_after_its_tracking() -> None:
    # b finishes at t = 5 s at x = 0 and holds there; a passes it at t = 5 s .. 10 s
    text = TWO.replace(
        "end = [-3.0, -1.0, 1.5]\nduration = 10.0", "end = [0.0, -1.0, 1.5]\nduration = 5.0"
    )
    fleet = parse_fleet(text, "two.toml")
    ts = np.array([4.0, 5.0, 7.0, 9.0])
    np.testing.assert_allclose(fleet.vehicles[1].reference_positions(ts)[2:, 0], [0.0, 0.0])
    (ap,) = reference_separation(fleet)
    assert ap.min_m == pytest.approx(2.0, abs=1e-3)  # a passes above b's hold point at x = 0
    assert ap.t_s == pytest.approx(5.0, abs=0.02)


def test_mission_file_vehicle_keeps_its_frame_and_gets_the_shared_obstacles(tmp_path) -> None:
    (tmp_path / "m.toml").write_text((ROOT / "missions" / "line.toml").read_text())
    text = """
name = "f"
[[vehicles]]
name = "a"
home = [10.0, 0.0, 0.0]
mission = "m.toml"
[[obstacles]]
center = [10.0, 5.0, 1.0]
radius = 0.3
safety_radius = 0.8
"""
    (tmp_path / "f.toml").write_text(text)
    fleet = load_fleet(tmp_path / "f.toml")
    v = fleet.vehicles[0]
    np.testing.assert_allclose(v.mission.reference.sample(0.0).eta[:3], [0.0, 0.0, 1.5])
    np.testing.assert_allclose(v.mission.obstacles[-1].center, [0.0, 5.0, 1.0])
    np.testing.assert_allclose(v.reference_positions(np.array([0.0]))[0], [10.0, 0.0, 1.5])


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (("radius = 0.3", "radius = -0.3"), "f.toml: obstacles[0].radius: Input should be greater"),
        (('name = "b"', 'name = "a"'), "f.toml: vehicles[1].name: 'a' is already vehicles[0]"),
        (("duration = 10.0\n[[vehicles]]", "[[vehicles]]"), "f.toml: vehicles[0].trajectory: type"),
        (
            ("min_separation = 1.0", "min_separation = 1.0\nsafety_radius = 0.5"),
            "f.toml: fleet: safety_radius (0.5 m) must be >= min_separation (1.0 m)",
        ),
        (
            ("home = [3.0, -1.0, 0.0]", "home = [-2.5, 0.5, 0.0]"),
            "f.toml: vehicles[1].home: b's home is 0.71 m (horizontally) from a's",
        ),
        (
            ('name = "b"', 'name = "b"\nsysid = 1'),
            "f.toml: vehicles[1].sysid: system id 1 is already used by vehicles[0]",
        ),
        (('name = "b"', 'name = "b"\nconnection = "px4"'), "f.toml: vehicles[1].connection:"),
        (('name = "b"', 'name = "b"\nconnection = "udpin:127.0.0.1:14541"\nautopilot = "px4"'),
         "f.toml: vehicles[1]: autopilot chooses the bundled mock's dialect"),
        (('name = "b"', 'name = "b"\nautopilot = "inav"'), "f.toml: vehicles[1].autopilot:"),
        (('name = "b"', 'name = "b"\nmock_options = ["blackout=5"]'),
         "f.toml: vehicles[1].mock_options: --mock-option: --blackout: want T0:DURATION"),
        (('name = "b"', 'name = "b"\nmock_options = ["sysid=7"]'),
         "f.toml: vehicles[1].mock_options: sysid: set by the fleet for each vehicle"),
        (('name = "b"', 'name = "b"\nconnection = "udpin:127.0.0.1:14541"\n'
          'mock_options = ["loss=0.1"]'),
         "f.toml: vehicles[1]: mock_options apply to a bundled mock"),
        (
            ('name = "b"', 'name = "b"\nspeed = 3'),
            "f.toml: vehicles[1].speed: unknown key (not in the fleet schema",
        ),
        (
            ('name = "a"', 'name = "a"\nmission = "x.toml"'),
            "f.toml: vehicles[0]: give either mission = FILE or inline",
        ),
        (
            ('type = "line"\nstart = [-3.0', 'type = "circle"\nstart = [-3.0'),
            "f.toml: vehicles[0].trajectory: type 'circle' needs center, radius, period",
        ),
        (
            ("duration = 10.0", "duration = 10.0\nradius = 2.0"),
            "f.toml: vehicles[0].trajectory.radius: unknown key for type 'line'",
        ),
        (
            ('name = "a"', 'name = "a"\nconnection = "udpin:0.0.0.0:14541"',
             'name = "b"', 'name = "b"\nconnection = "udpin:127.0.0.1:14541"'),
            "f.toml: vehicles[1].connection: b's 'udpin:127.0.0.1:14541' is the same port as "
            "a's 'udpin:0.0.0.0:14541' (vehicles[0]): one connection per vehicle",
        ),
        (
            ('name = "b"', 'name = "b"\nsysid = 1\nconnection = "udpin:127.0.0.1:14541"'),
            "f.toml: vehicles[1].sysid: system id 1 is already used by vehicles[0]",
        ),
        (
            ("min_separation = 1.0", 'min_separation = 1.0\nyielding = "polite"'),
            "f.toml: fleet.yielding: Input should be 'mutual' or 'priority' (got 'polite')",
        ),
    ],
)
def test_invalid_fleet_names_the_key_path(edit: tuple[str, ...], expected: str) -> None:
    text = TWO
    for old, new in zip(edit[::2], edit[1::2], strict=True):
        assert old in text
        text = text.replace(old, new, 1)
    msg = _err(text)
    assert "\n" not in msg
    assert msg.startswith(expected), msg


def test_missing_mission_file_is_named(tmp_path) -> None:
    (tmp_path / "f.toml").write_text(
        'name = "f"\n[[vehicles]]\nname = "a"\nhome = [0, 0, 0]\nmission = "nope.toml"\n'
    )
    with pytest.raises(MissionError) as info:
        load_fleet(tmp_path / "f.toml")
    assert str(info.value).startswith(f"{tmp_path / 'f.toml'}: vehicles[0].mission: ")
    assert "nope.toml: cannot read" in str(info.value)


def test_plan_errors_inside_a_vehicle_carry_its_key_path() -> None:
    old = 'type = "line"\nstart = [-3.0, 1.0, 1.5]\nend = [3.0, 1.0, 1.5]\nduration = 10.0'
    assert old in TWO
    text = TWO.replace(
        old, 'type = "hover"\nposition = [-3.0, 1.0, 1.5]\n[vehicles.plan]\nlaps = 2'
    )
    msg = _err(text)
    assert msg.startswith("f.toml: vehicles[0].plan.laps:"), msg


def test_detects_fleet_documents(tmp_path) -> None:
    assert is_fleet_document(FLEETS / "swap.toml")
    assert not is_fleet_document(ROOT / "missions" / "line.toml")
    (tmp_path / "bad.toml").write_text("name = [")
    assert not is_fleet_document(tmp_path / "bad.toml")


@pytest.mark.parametrize("name", ["swap", "four_cross", "shared_obstacle"])
def test_bundled_fleets_load_and_their_references_collide(name: str) -> None:
    fleet = load_fleet(FLEETS / f"{name}.toml")
    worst = min(reference_separation(fleet), key=lambda ap: ap.min_m)
    assert worst.min_m < fleet.min_separation  # what the cross-vehicle term has to fix


def test_pairwise_min_of_tracks_pairs_nearest_samples() -> None:
    t = np.linspace(0.0, 10.0, 501)
    pa = np.stack([t - 5.0, np.zeros_like(t), np.full_like(t, 1.5)], axis=1)
    tb = t + 0.004  # another clock phase, within tolerance
    pb = np.stack([5.0 - tb, np.full_like(tb, 0.8), np.full_like(tb, 1.5)], axis=1)
    out = pairwise_min({"a": (t, pa), "b": (tb, pb)})
    d, when = out["a-b"]
    assert d == pytest.approx(0.8, abs=0.01)
    assert when == pytest.approx(5.0, abs=0.03)
    far = pairwise_min({"a": (t, pa), "b": (tb + 100.0, pb)})
    assert far["a-b"][0] == float("inf")


def _gcs(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli", *args],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=ROOT,
    )


def test_gcs_check_fleet_warns_and_strict_refuses() -> None:
    ok = _gcs("check", str(FLEETS / "swap.toml"))
    assert ok.returncode == 0, ok.stderr
    assert "a-b: 0.0" in ok.stdout and "COLLIDE" in ok.stdout
    assert "WARNING: separation: references a-b collide" in ok.stdout
    assert ok.stdout.count("Theorem 1:") == 2
    strict = _gcs("check", "--strict", str(FLEETS / "swap.toml"))
    assert strict.returncode == 2
    assert "fleet refused (--strict: warnings are errors): separation" in strict.stderr


def test_gcs_check_invalid_fleet_exit_2(tmp_path) -> None:
    (tmp_path / "f.toml").write_text(TWO.replace("radius = 0.3", "radius = -0.3"))
    res = _gcs("check", str(tmp_path / "f.toml"))
    assert res.returncode == 2
    assert res.stderr.strip().startswith("invalid fleet: ")
    assert "obstacles[0].radius" in res.stderr


def test_gcs_run_fleet_refuses_bad_options_before_flying(tmp_path) -> None:
    res = _gcs("run", str(FLEETS / "swap.toml"), "--headless", "--connect", "udpin:127.0.0.1:1")
    assert res.returncode == 2 and "not available for a fleet" in res.stderr
    res = _gcs("run", str(FLEETS / "swap.toml"), "--quiet")  # the TUI has no --quiet
    assert res.returncode == 2 and "--headless only" in res.stderr
    res = _gcs("run", str(FLEETS / "swap.toml"), "--headless", "--mock-option", "sysid=7")
    assert res.returncode == 2 and "set per vehicle by the fleet" in res.stderr
    res = _gcs("run", str(FLEETS / "swap.toml"), "--headless", "--mock-option", "nosuch=1")
    assert res.returncode == 2 and "--mock-option" in res.stderr
    (tmp_path / "f.toml").write_text(TWO.replace("home = [3.0, -1.0, 0.0]", "home = [3.0, 0.0]"))
    res = _gcs("run", str(tmp_path / "f.toml"), "--headless")
    assert res.returncode == 2
    assert res.stderr.startswith("invalid fleet: ") and "vehicles[1].home" in res.stderr
    assert not (ROOT / "runs").exists() or not any(
        p.name.endswith("_two") for p in (ROOT / "runs").iterdir()
    )


def _many(n: int) -> str:
    """A fleet of ``n`` hovering vehicles on a 3 m grid (ten to a row)."""
    lines = ['name = "many"']
    for i in range(n):
        x, y = 3.0 * (i % 10), 3.0 * (i // 10)
        lines += ["[[vehicles]]", f'name = "v{i}"', f"home = [{x}, {y}, 0.0]",
                  "[vehicles.trajectory]", 'type = "hover"', f"position = [{x}, {y}, 1.5]",
                  "[vehicles.plan]", "duration = 5.0"]
    return "\n".join(lines) + "\n"


def test_a_fleet_has_at_most_sixteen_vehicles() -> None:
    from gcs.fleet.schema import MAX_VEHICLES

    assert MAX_VEHICLES == 16
    assert len(parse_fleet(_many(16), "f.toml").vehicles) == 16
    for n in (17, 100):
        msg = _err(_many(n))
        assert msg == (f"f.toml: vehicles[16]: {n} vehicles listed; a fleet has at most 16 "
                       "(the first over the limit: 'v16')"), msg


def test_gcs_run_refuses_a_hundred_vehicles_or_one_port_twice_before_connecting(
    tmp_path: Path,
) -> None:
    """Exit 2, one line naming the key and the vehicle, and no run directory: nothing started,
    nothing connected."""
    (tmp_path / "many.toml").write_text(_many(100), encoding="utf-8")
    text = TWO.replace('name = "a"', 'name = "a"\nconnection = "udpin:127.0.0.1:14541"', 1)
    text = text.replace('name = "b"', 'name = "b"\nconnection = "udp:0.0.0.0:14541"', 1)
    (tmp_path / "port.toml").write_text(text, encoding="utf-8")
    for name, key, who in (("many", "vehicles[16]", "'v16'"),
                           ("port", "vehicles[1].connection", "b's")):
        out = tmp_path / f"run_{name}"
        res = _gcs("run", str(tmp_path / f"{name}.toml"), "--headless", "--out", str(out))
        assert res.returncode == 2, res.stderr
        line = res.stderr.strip()
        assert "\n" not in line and line.startswith("invalid fleet: "), line
        assert f": {key}: " in line and who in line, line
        assert not out.exists()


def test_fleet_vehicles_fly_one_clock_governor_off_ramp_kept():
    """A mission asks for the governor (the default); in a fleet every vehicle's reference must
    run on the one clock the separation check used, so the governor is off, the ramp kept."""
    from gcs.mission import load_mission

    circle = load_mission(ROOT / "missions" / "circle.toml")
    assert circle.plan.timing.governor  # a mission file's default
    for path in sorted((ROOT / "fleets").glob("*.toml")):
        for v in load_fleet(path).vehicles:
            assert v.mission.plan.timing.governor is False, v.name
            assert v.mission.plan.timing.start_ramp_s == circle.plan.timing.start_ramp_s
