"""GUID_TIMEOUT on the ArduPilot mock, from its own state log: when setpoints stop, the vehicle
keeps flying the last velocity for GUID_TIMEOUT s of vehicle time, then its target becomes zero
and it hovers, still in GUIDED, without a STATUSTEXT (ArduCopter's mode_guided behaviour).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from pymavlink import mavutil

from mavcommon import ardupilot as ap
from sitl_mock.testing import MavClient, running_mock

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SPEED = 2.0
FORWARD = 0.8  # m/s, body forward (below u_max 1 m/s)
MASK_VEL_YAWRATE = 1479


def _statustexts_after(tlog: Path, t_epoch: float) -> list[str]:
    """STATUSTEXTs the mock (sysid 1) sent at or after tlog time ``t_epoch``."""
    log = mavutil.mavlink_connection(str(tlog), dialect="common", robust_parsing=True)
    out = []
    try:
        while True:
            m = log.recv_match(type="STATUSTEXT")
            if m is None:
                return out
            if m.get_srcSystem() == 1 and m._timestamp >= t_epoch:
                out.append(str(m.text))
    finally:
        log.close()


@pytest.mark.parametrize("guid_timeout", [3.0, 1.0])
def test_guid_timeout_from_the_state_log(tmp_path: Path, guid_timeout: float) -> None:
    log = tmp_path / "mock"
    with running_mock(speed=SPEED, autopilot="ardupilot", prearm_s=1.0, log=str(log),
                      param=[f"GUID_TIMEOUT={guid_timeout}"]) as mock, \
            MavClient(mock.gcs_url) as c:
        c.wait_heartbeat(10, autopilot=3)
        c.wait("LOCAL_POSITION_NED", timeout=10)  # the EKF has GPS
        assert c.command(176, 1, ap.GUIDED).result == 0
        assert c.command(400, 1).result == 0
        assert c.command(22, 0, 0, 0, 0, 0, 0, 2.0).result == 0
        c.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 1950, timeout=10)
        c.stream(4.0 / SPEED, 10.0, lambda: c.send_velocity(8, FORWARD, 0.0, 0.0))
        c.drain((guid_timeout + 4.0) / SPEED)  # silence: past GUID_TIMEOUT and settled
        hb = c.wait_heartbeat(3, autopilot=3)
        assert hb.custom_mode == ap.GUIDED and hb.base_mode & 0x80
    summary = json.loads((log / "summary.json").read_text())
    with open(log / "setpoints.csv", newline="") as f:
        t_last = float(list(csv.DictReader(f))[-1]["t"])
    with open(log / "state.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if float(r["t"]) >= t_last]
    assert all(r["mode"] == "GUIDED" and r["armed"] == "1" for r in rows)

    def fwd(t: float) -> float:
        return float(min(rows, key=lambda r: abs(float(r["t"]) - t))["u"])

    # the last velocity is kept for GUID_TIMEOUT ...
    for dt in (0.2, guid_timeout / 2, guid_timeout - 0.05):
        assert fwd(t_last + dt) == pytest.approx(FORWARD, abs=0.02), dt
    # ... then the target is zero: the velocity decays with the loop's 0.5 s time constant
    assert fwd(t_last + guid_timeout + 0.5) < 0.45 * FORWARD
    late = [r for r in rows if float(r["t"]) >= t_last + guid_timeout + 2.5]
    assert late and all(abs(float(r["u"])) < 0.05 and abs(float(r["v"])) < 0.05 for r in late)
    assert all(abs(float(r["z"]) - 2.0) < 0.05 for r in late)  # hovering at its height
    assert summary["ardupilot"]["guided_timeouts"] == [pytest.approx(t_last + guid_timeout,
                                                                     abs=0.01)]
    assert summary["ardupilot"]["guid_timeout_s"] == guid_timeout
    # silent: no STATUSTEXT from the mock after the last setpoint
    tlog_t_last = _tlog_time_of_sim(log / "traffic.tlog", t_last)
    assert "EKF3 IMU0 is using GPS" in _statustexts_after(log / "traffic.tlog", 0.0)
    assert _statustexts_after(log / "traffic.tlog", tlog_t_last) == []


def _tlog_time_of_sim(tlog: Path, t_sim: float) -> float:
    """tlog timestamp (epoch s) of simulated ``t_sim``: the mock stamps each frame with
    epoch_start + simulated time, so any message carrying time_boot_ms gives the offset."""
    log = mavutil.mavlink_connection(str(tlog), dialect="common", robust_parsing=True)
    try:
        while True:
            m = log.recv_match(type=["ATTITUDE", "GLOBAL_POSITION_INT"])
            assert m is not None, "no time-stamped message from the mock in the tlog"
            if m.get_srcSystem() == 1:
                return m._timestamp - m.time_boot_ms / 1000.0 + t_sim
    finally:
        log.close()
