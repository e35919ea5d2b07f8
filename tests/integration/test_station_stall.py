"""The station stopped at real time (issue 26, item 2): `gcs run --headless --connect` against
a sitl-mock at --speed 1 (wall clock), the station's process SIGSTOPped mid-mission.

- 0.5 s (less than PX4's COM_OF_LOSS_T, 1 s): the flight goes on, no failsafe on the vehicle,
  and the record notes the stall (a ``station_stall`` event of ~0.5 s wall, summary.json's
  ``station_stalls``).
- then 3 s: the vehicle's own offboard-loss failsafe fires (the mock's, after 1 s without a
  setpoint: Hold). On SIGCONT the station reports the stall and the vehicle's failsafe (the
  flight's reason names both), does not fight it (no OFFBOARD again, no setpoint after the
  vehicle left OFFBOARD), lands it, and writes a complete record.

One flight for both (~25 s of wall time). The lockstep stalls (a stopped process freezes the
world) are tests/integration/test_lockstep.py's; the mock stopped at --speed 10,
test_clock_stall.py's.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from gcs.record import read_control_csv, read_events  # noqa: E402
from sitl_mock.testing import running_mock  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
OFFBOARD = 0x00060000

pytestmark = [pytest.mark.integration]

MISSION = """\
name = "stall_hover"
description = "Hover 1 m above home for 8 s (the station is stopped twice)."

[vehicle]
tau = [0.5, 0.5, 0.333, 0.2]
u_max = 1.0
takeoff_altitude = 1.0

[trajectory]
type = "hover"
position = [0.0, 0.0, 1.0]
yaw = { mode = "fixed", yaw_deg = 0.0 }

[plan]
duration = 8.0
hold_s = 0.5
"""


def _rows(out: Path) -> int:
    p = out / "control.csv"
    return max(p.read_bytes().count(b"\n") - 1, 0) if p.exists() else 0


def _last_t(out: Path) -> float:
    lines = (out / "control.csv").read_bytes().splitlines()
    return float(lines[-1].split(b",")[1])


def _wait_rows(proc: subprocess.Popen, out: Path, n: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while _rows(out) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"never {n} control steps"
        time.sleep(0.01)


def _stop(pid: int, seconds: float) -> None:
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        os.kill(pid, signal.SIGCONT)


def test_a_short_stall_is_noted_and_a_long_one_is_left_to_the_vehicle(tmp_path: Path) -> None:
    mission = tmp_path / "stall_hover.toml"
    mission.write_text(MISSION)
    out, mock_log = tmp_path / "run", tmp_path / "mock"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with running_mock(speed=1, mission=str(mission), log=str(mock_log)) as mock:
        proc = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "run", str(mission), "--headless", "--connect",
             mock.api_url, "--out", str(out)],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            _wait_rows(proc, out, 15, 90)  # tracking: 1.5 s in
            t_short = _last_t(out)
            _stop(proc.pid, 0.5)
            rows_after_short = _rows(out)
            _wait_rows(proc, out, rows_after_short + 15, 30)  # it flies on
            t_long = _last_t(out)
            _stop(proc.pid, 3.0)
            _stdout, stderr = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert proc.returncode == 1, stderr
    s = json.loads((out / "summary.json").read_text())
    mock_s = json.loads((mock_log / "summary.json").read_text())
    # the short stall: no failsafe; the only one the vehicle took is the long stall's
    fs = mock_s["failsafes"]
    assert len(fs) == 1 and fs[0]["why"] == "offboard lost", fs
    assert fs[0]["t"] > t_long + 0.9  # COM_OF_LOSS_T after the last setpoint before it
    cols = read_control_csv(out / "control.csv")
    t = cols["t_vehicle_s"]
    assert ((t > t_short + 0.4) & (t < t_long)).sum() >= 10  # tracked on after the short one
    # both stalls in the record: events, summary counts
    stalls = [e for e in read_events(out / "events.jsonl") if e["kind"] == "station_stall"]
    assert [round(e["wall_s"]) for e in stalls] in ([0, 3], [1, 3]), stalls
    assert 0.4 < stalls[0]["wall_s"] < 0.9 and 2.8 < stalls[1]["wall_s"] < 3.5
    assert s["station_stalls"]["count"] == 2
    assert 2.8 < s["station_stalls"]["max_wall_s"] < 3.5
    # reported for what it is: the station's stall, then the vehicle's failsafe
    assert s["result"] == "aborted"
    assert "after the station stalled" in s["reason"] and "failsafe" in s["reason"], s["reason"]
    assert "telemetry lost" not in s["reason"]
    # not fought: after the vehicle left OFFBOARD, no OFFBOARD again and no setpoint from
    # the station; it landed and disarmed; the record is complete
    log = mavutil.mavlink_connection(str(out / "telemetry.tlog"), dialect="common")
    left_at = None
    boot_s = 0.0  # the vehicle time of its latest message that carried one
    late_setpoints = offboard_again = 0
    while (m := log.recv_match()) is not None:
        kind, vehicle = m.get_type(), m.get_srcSystem() == 1
        if vehicle and hasattr(m, "time_boot_ms"):
            boot_s = m.time_boot_ms / 1000.0
        if kind == "HEARTBEAT" and vehicle and m.type != 6:
            if left_at is None and m.custom_mode != OFFBOARD and boot_s >= fs[0]["t"] - 0.1:
                left_at = m._timestamp
            elif left_at is not None and m.custom_mode == OFFBOARD:
                offboard_again += 1
        elif (kind == "SET_POSITION_TARGET_LOCAL_NED" and not vehicle
              and left_at is not None and m._timestamp > left_at):
            late_setpoints += 1
    assert left_at is not None, "the vehicle's failsafe Hold is not in the tlog"
    assert offboard_again == 0 and late_setpoints == 0
    assert s["ended_landed_disarmed"] is True
    assert s["record"]["complete"] is True and mock_s["disarms"] == 1

