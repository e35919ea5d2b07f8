"""Fleets flown on the bundled mock (one real sitl-mock process per vehicle, --instance i,
--home-offset home), the separation judged from the tlogs: every vehicle's
LOCAL_POSITION_NED, read here with pymavlink, converted NED -> ENU and moved by its home into
the fleet's frame, compared on the tlogs' common wall clock.

With the cross-vehicle term on (and its separation guard), every bundled fleet keeps the limit
although its references collide; with both off ([fleet] avoidance = false), the same fleets
lose it, the monitor records the breach and holds every vehicle, and the separation lost is
their doing. The flights run in lockstep (docs/lockstep.md): every vehicle's world advances
together on one fleet clock, so the tracks are compared on the vehicles' own time, and the
same fleet flown twice keeps the same separation. A loop that runs late is the guard's case,
tested on the model (tests/controller/test_separation_guard.py, tests/gcs/test_fleet_board.py)
and in the wall-clock fleet TUI test."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from gcs.fleet import load_fleet, reference_separation
from gcs.fleet.run import run_fleet

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
def _track(tlog: Path, sysid: int, home: list[float]) -> tuple[np.ndarray, np.ndarray]:
    conn = mavutil.mavlink_connection(str(tlog))
    t, p = [], []
    while (m := conn.recv_match(type="LOCAL_POSITION_NED")) is not None:
        if m.get_srcSystem() == sysid:
            t.append(m.time_boot_ms / 1000.0)  # lockstep: one fleet clock for every vehicle
            p.append([m.y + home[0], m.x + home[1], -m.z + home[2]])  # NED -> ENU, + home
    conn.close()
    return np.array(t), np.array(p)


def _min_separation(run_dir: Path, fleet) -> dict[str, float]:
    tracks = {
        v.name: _track(run_dir / v.name / "telemetry.tlog", v.sysid, v.home.tolist())
        for v in fleet.vehicles
    }
    out = {}
    for a, b in fleet.pairs:
        ta, pa = tracks[a.name]
        tb, pb = tracks[b.name]
        assert len(ta) > 100 and len(tb) > 100
        keep = (ta >= tb[0]) & (ta <= tb[-1])
        pbi = np.stack([np.interp(ta[keep], tb, pb[:, i]) for i in range(3)], axis=1)
        out[f"{a.name}-{b.name}"] = float(np.min(np.linalg.norm(pa[keep] - pbi, axis=1)))
    return out


def _fly(tmp_path: Path, name: str, avoidance: bool):
    """fleets/NAME.toml (with ``avoidance = false`` added when not ``avoidance``) flown in
    lockstep into ``tmp_path/run``: the fleet, the result, summary.json, the tlogs' minima."""
    path = ROOT / "fleets" / f"{name}.toml"
    if not avoidance:
        text = path.read_text().replace("[fleet]\n", "[fleet]\navoidance = false\n", 1)
        path = tmp_path / f"{name}.toml"
        path.write_text(text)
    fleet = load_fleet(path)
    res = run_fleet(fleet, tmp_path / "run", lockstep=True)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    return fleet, res, summary, _min_separation(tmp_path / "run", fleet)


#: the tests that read the swap fleet's flight with the term on: one worker, so one flight
SWAP_GROUP = pytest.mark.xdist_group("fleet_swap")


@pytest.fixture(scope="module")
def swap_flown(tmp_path_factory: pytest.TempPathFactory):
    """fleets/swap.toml flown once in lockstep with the cross-vehicle term on (:func:`_fly`):
    the separation test's swap case checks it, and it is the first of the two flights the
    fly-twice test compares. Its tests are in :data:`SWAP_GROUP`."""
    return _fly(tmp_path_factory.mktemp("swap"), "swap", avoidance=True)


def _check_summary(summary: dict, fleet, seps: dict[str, float]) -> None:
    assert set(summary["vehicles"]) == {v.name for v in fleet.vehicles}
    assert summary["separation_limit_m"] == fleet.min_separation
    # the monitor samples each pair at the fleet's barriers, the tlogs at every position
    # report of each vehicle: the same minimum within the distance flown between two samples
    for key, d in seps.items():
        assert summary["pairs"][key] == pytest.approx(d, abs=3e-2)
    assert summary["min_separation_m"] == pytest.approx(min(seps.values()), abs=3e-2)


@pytest.mark.parametrize(
    "name", [pytest.param("swap", marks=SWAP_GROUP), "four_cross", "shared_obstacle"]
)
def test_fleet_keeps_its_separation(
    tmp_path: Path, name: str, request: pytest.FixtureRequest
) -> None:
    if name == "swap":
        fleet, res, summary, seps = request.getfixturevalue("swap_flown")
    else:
        fleet, res, summary, seps = _fly(tmp_path, name, avoidance=True)
    run = res.run_dir
    # the references themselves collide: only the cross-vehicle term separates the vehicles
    assert min(ap.min_m for ap in reference_separation(fleet)) < fleet.min_separation
    _check_summary(summary, fleet, seps)
    assert min(seps.values()) >= fleet.min_separation, seps
    assert summary["breaches"] == []
    guarded = summary["guarded_steps"]  # the separation guard ran in every vehicle's loop
    assert set(guarded) == {v.name for v in fleet.vehicles}
    assert all(isinstance(n, int) and n >= 0 for n in guarded.values())
    for v in fleet.vehicles:
        vs = summary["vehicles"][v.name]
        assert vs["result"] == "completed", (v.name, vs["reason"])
        control = (run / v.name / "control.csv").read_text()
        # control.csv marks the NMPC steps the guard changed (its fallbacks are counted too)
        assert control.count("+guarded") <= guarded[v.name]
    assert res.exit_code == 0, summary["reason"]
    if name == "swap":  # gcs report draws the fleet on one top view
        from gcs.fleet.report import make_fleet_report

        md = make_fleet_report(run).read_text()
        assert (run / "fleet_top_view.png").stat().st_size > 10_000
        # the report prints the fleet summary's figure (the monitor's samples)
        assert f"| a-b | {summary['pairs']['a-b']:.3f} | ok |" in md
        row = next(line for line in md.splitlines() if line.startswith("| [a](a/report.md)"))
        assert row.startswith(f"| [a](a/report.md) | completed | {summary['rmse_m']['a']:.3f} |")
        assert row.endswith(f"| {summary['guarded_steps']['a']} |")
        assert (run / "a" / "report.md").exists()


@pytest.mark.parametrize("name", ["swap", "four_cross"])
def test_without_the_cross_vehicle_term_the_separation_is_lost(tmp_path: Path, name) -> None:
    fleet, res, summary, seps = _fly(tmp_path, name, avoidance=False)
    _check_summary(summary, fleet, seps)
    assert min(seps.values()) < fleet.min_separation, seps
    assert summary["breaches"], "the monitor must record the breach"
    first = summary["breaches"][0]
    assert first["action"] == "hold_all" and first["distance_m"] < fleet.min_separation
    assert res.exit_code == 1
    assert set(summary["guarded_steps"].values()) == {0}  # the guard is off with the term
    for v in fleet.vehicles:  # every vehicle was stopped, and told why
        assert summary["vehicles"][v.name]["result"] == "aborted"
        events = (tmp_path / "run" / v.name / "events.jsonl").read_text()
        assert "separation_breach" in events


def test_land_all_lands_every_vehicle_on_a_breach(tmp_path: Path) -> None:
    text = (ROOT / "fleets" / "swap.toml").read_text()
    text = text.replace('on_separation_loss = "hold_all"', 'on_separation_loss = "land_all"')
    text = text.replace("[fleet]\n", "[fleet]\navoidance = false\n", 1)
    path = tmp_path / "swap_land.toml"
    path.write_text(text)
    fleet = load_fleet(path)
    res = run_fleet(fleet, tmp_path / "run", lockstep=True)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert res.exit_code == 1
    assert summary["breaches"][0]["action"] == "land_all"
    for v in fleet.vehicles:
        vs = summary["vehicles"][v.name]
        assert vs["result"] == "aborted" and vs["ended_landed_disarmed"] is True
        # the vehicle itself switched to AUTO.LAND (its own log of accepted modes)
        events = (tmp_path / "run" / v.name / "events.jsonl").read_text()
        assert "AUTO.LAND" in events


def test_a_px4_and_an_ardupilot_vehicle_fly_one_fleet(tmp_path: Path) -> None:
    """swap with b as the ArduCopter-like mock (--autopilot ardupilot): both dialects in one
    fleet, the separation kept; b's HEARTBEAT says ArduPilot, a's PX4."""
    text = (ROOT / "fleets" / "swap.toml").read_text()
    text = text.replace('name = "b"\n', 'name = "b"\nautopilot = "ardupilot"\n', 1)
    path = tmp_path / "mixed.toml"
    path.write_text(text)
    fleet = load_fleet(path)
    res = run_fleet(fleet, tmp_path / "run", lockstep=True)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert res.exit_code == 0, summary["reason"]
    seps = _min_separation(tmp_path / "run", fleet)
    assert seps["a-b"] >= fleet.min_separation
    autopilots = {}
    for v in fleet.vehicles:
        conn = mavutil.mavlink_connection(str(tmp_path / "run" / v.name / "telemetry.tlog"))
        while (m := conn.recv_match(type="HEARTBEAT")) is not None:
            if m.get_srcSystem() == v.sysid:
                autopilots[v.name] = m.autopilot
                break
        conn.close()
    assert autopilots == {"a": mavutil.mavlink.MAV_AUTOPILOT_PX4,
                          "b": mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA}


@SWAP_GROUP
def test_a_fleet_in_lockstep_flies_the_same_twice(tmp_path: Path, swap_flown) -> None:
    """Every vehicle's world on one fleet clock: the same fleet flown twice (the first flight
    is :func:`swap_flown`) gives every vehicle the same record (gcs.testing.compare_flights)
    and the same separation."""
    from gcs.testing import compare_flights

    fleet, first, _, _ = swap_flown
    runs = [first, run_fleet(fleet, tmp_path / "run2", lockstep=True)]
    for res in runs:
        assert res.exit_code == 0, res.summary["reason"]
    for v in fleet.vehicles:
        assert compare_flights(runs[0].run_dir / v.name, runs[1].run_dir / v.name) == []
    assert runs[0].summary["pairs"] == runs[1].summary["pairs"]
    assert runs[0].summary["clock"] == "lockstep" and runs[0].summary["lockstep_steps"] > 100


def test_sigterm_lands_the_fleet_and_stops_its_mocks(tmp_path: Path) -> None:
    """`gcs run FLEET --headless --lockstep` sent SIGTERM mid-mission: every vehicle lands
    and disarms (its own tlog), the run is recorded as not completed with the signal named,
    the command exits 1, and no bundled mock it started is left running."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "run", str(ROOT / "fleets" / "swap.toml"),
         "--headless", "--lockstep", "--quiet", "--out", str(out)],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        ctl = out / "a" / "control.csv"
        while time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()[1][-2000:]
            if ctl.exists() and len(ctl.read_text().splitlines()) > 50:
                break
            time.sleep(0.05)
        else:
            raise AssertionError("the fleet never tracked")
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=20)
    assert proc.returncode == 1, err[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["result"] != "completed" and "SIGTERM" in summary["reason"], summary["reason"]
    for name, sysid in (("a", 1), ("b", 2)):
        log = mavutil.mavlink_connection(str(out / name / "telemetry.tlog"), dialect="common")
        last = None
        while (m := log.recv_match(type="HEARTBEAT")) is not None:
            if m.get_srcSystem() == sysid:
                last = m
        log.close()
        assert last is not None and not last.base_mode & 128, f"{name} ended armed"
    left = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmd = (Path("/proc") / pid / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if "sitl_mock" in cmd and str(out) in cmd:
            left.append(int(pid))
    assert left == [], f"mocks left running: {left}"
