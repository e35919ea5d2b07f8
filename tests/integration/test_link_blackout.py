"""Link bursts (issue 26, item 3), in lockstep: ``sitl-mock --blackout T0:DURATION`` drops
every datagram both ways from vehicle time T0 for DURATION s.

- 0.5 s mid-mission (under the station's telemetry-lost bound and PX4's COM_OF_LOSS_T, 1 s):
  ridden through, the mission completes, no failsafe;
- 1.5 s: the station calls the telemetry lost, the vehicle's own offboard-loss failsafe holds
  it, and once the link is back the station lands it (the documented policy: a loss beyond
  the bound ends the mission; docs/flight-engine.md);
- either way no stale setpoint is ever replayed: every setpoint the vehicle accepted after the
  blackout carries the vehicle time it was sent at (read from the mock's own traffic log);
- in a fleet (a vehicle's ``mock_options`` in the fleet file), the other vehicle keeps its
  separation while one vehicle's link is gone;
- a failsafe that lands the vehicle during the blackout is left to land it (no Hold first).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs.fleet.run import run_fleet
from gcs.fleet.schema import load_fleet
from gcs.testing import fly_lockstep
from sitl_mock.lockstep import LOCKSTEP_EPOCH_S

ROOT = Path(__file__).resolve().parents[2]
HOVER = ROOT / "missions" / "hover.toml"
#: hover.toml in lockstep: tracking from vehicle time 11.0 s to 23.0 s
T0 = 15.0
OFFBOARD = 0x00060000  # PX4 custom_mode of OFFBOARD
LAND = 0x06040000  # ... of AUTO.LAND

pytestmark = [pytest.mark.integration]


def _setpoints_received(traffic: Path, sysid: int = 1) -> list[tuple[float, float]]:
    """(vehicle time the mock received it, its time_boot_ms in s) of every
    SET_POSITION_TARGET_LOCAL_NED in the mock's traffic log (frames it parsed)."""
    log = mavutil.mavlink_connection(str(traffic), dialect="common")
    out = []
    while (m := log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
        if m.get_srcSystem() != sysid:
            out.append((m._timestamp - LOCKSTEP_EPOCH_S, m.time_boot_ms / 1000.0))
    return out


def _no_stale_setpoint(traffic: Path, end: float) -> int:
    """Every setpoint received after the blackout ends was sent then (its time_boot_ms
    within one control period of its arrival); returns how many there were."""
    after = [(t, tb) for t, tb in _setpoints_received(traffic) if t >= end]
    stale = [(t, tb) for t, tb in after if not (end <= tb and abs(t - tb) <= 0.1)]
    assert not stale, f"{len(stale)} stale setpoints after the blackout, e.g. {stale[:3]}"
    return len(after)


def test_a_short_blackout_is_ridden_through(tmp_path: Path) -> None:
    f = fly_lockstep(HOVER, tmp_path / "run", mock_options={"blackout": f"{T0}:0.5"})
    assert f.exit_code == 0, f.reason
    ms = f.mock_summary
    assert ms["failsafes"] == []
    assert ms["rejected"]["dropped_out_blackout"] > 10  # the link was gone: telemetry lost
    during = [t for t, _tb in _setpoints_received(f.run_dir / "mock" / "traffic.tlog")
              if T0 < t < T0 + 0.5]
    assert during == []
    assert _no_stale_setpoint(f.run_dir / "mock" / "traffic.tlog", T0 + 0.5) > 50


def test_a_long_blackout_is_left_to_the_vehicle_then_landed(tmp_path: Path) -> None:
    f = fly_lockstep(HOVER, tmp_path / "run", mock_options={"blackout": f"{T0}:1.5"})
    assert (f.result, f.exit_code) == ("aborted", 1)
    assert f.reason.startswith("telemetry lost"), f.reason
    fs = f.mock_summary["failsafes"]
    assert [x["why"] for x in fs] == ["offboard lost"] and T0 < fs[0]["t"] < T0 + 1.5
    assert f.summary["ended_landed_disarmed"] is True and f.mock_summary["disarms"] == 1
    assert f.summary["record"]["complete"] is True
    _no_stale_setpoint(f.run_dir / "mock" / "traffic.tlog", T0 + 1.5)
    # the station did not fight the failsafe: no setpoint after it, and OFFBOARD not re-entered
    setpoints = _setpoints_received(f.run_dir / "mock" / "traffic.tlog")
    assert not [t for t, _tb in setpoints if t > fs[0]["t"]]
    log = mavutil.mavlink_connection(str(f.run_dir / "mock" / "traffic.tlog"), dialect="common")
    offboard_after = 0
    while (m := log.recv_match(type="HEARTBEAT")) is not None:
        t = m._timestamp - LOCKSTEP_EPOCH_S
        if m.get_srcSystem() == 1 and t > fs[0]["t"] and m.custom_mode == OFFBOARD:
            offboard_after += 1
    assert offboard_after == 0


def test_a_fleet_keeps_its_separation_while_one_link_is_gone(tmp_path: Path) -> None:
    """swap: a and b pass the centre at t = 7.23 s of tracking (vehicle time ~28 s): a's link
    goes away for 1.5 s just before it."""
    text = (ROOT / "fleets" / "swap.toml").read_text()
    text = text.replace('name = "a"\n', 'name = "a"\nmock_options = ["blackout=25:1.5"]\n', 1)
    (tmp_path / "swap.toml").write_text(text)
    fleet = load_fleet(tmp_path / "swap.toml")
    assert fleet.vehicles[0].mock_options == {"blackout": "25:1.5"}
    res = run_fleet(fleet, tmp_path / "run", lockstep=True)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    a = json.loads((tmp_path / "run" / "a" / "mock" / "summary.json").read_text())
    b = json.loads((tmp_path / "run" / "b" / "mock" / "summary.json").read_text())
    assert a["rejected"]["dropped_out_blackout"] > 10 and "rejected" not in b or (
        "dropped_out_blackout" not in b["rejected"])
    assert res.results["a"][0] == "aborted" and res.results["a"][1].startswith("telemetry lost")
    assert res.results["b"] == ("completed", "mission flown")
    assert summary["breaches"] == []
    assert summary["min_separation_m"] > fleet.min_separation
    assert [x["why"] for x in a["failsafes"]] == ["offboard lost"] and b["failsafes"] == []
    _no_stale_setpoint(tmp_path / "run" / "a" / "mock" / "traffic.tlog", 26.5)


def test_a_failsafe_landing_is_not_overridden(tmp_path: Path) -> None:
    """The vehicle's failsafe lands (COM_OBL_RC_ACT 4, after COM_OF_LOSS_T 0.5 s) inside a
    0.8 s blackout, before the station's telemetry-lost bound: back on the link, the station
    finds it out of OFFBOARD and landing, and leaves it so (no Hold first, no new command)."""
    f = fly_lockstep(HOVER, tmp_path / "run", mock_options=[
        f"blackout={T0}:0.8", "param=COM_OBL_RC_ACT=4", "param=COM_OF_LOSS_T=0.5"])
    assert (f.result, f.exit_code) == ("aborted", 1)
    assert "left OFFBOARD (now AUTO.LAND)" in f.reason, f.reason
    fs = f.mock_summary["failsafes"]
    assert [(x["why"], x["action"]) for x in fs] == [("offboard lost", "land")]
    log = mavutil.mavlink_connection(str(f.run_dir / "mock" / "traffic.tlog"), dialect="common")
    modes = set()
    while (m := log.recv_match(type="HEARTBEAT")) is not None:
        armed = m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if m.get_srcSystem() == 1 and armed and m._timestamp - LOCKSTEP_EPOCH_S > fs[0]["t"]:
            modes.add(m.custom_mode)
    assert modes == {LAND}, [hex(x) for x in modes]  # never Hold (0x03040000) in between
    assert f.summary["ended_landed_disarmed"] is True
