"""MAVProxy, ArduPilot's own console, flies ``sitl-mock --autopilot ardupilot`` over loopback.

MAVProxy recognises the vehicle as an ArduCopter from its HEARTBEAT and uses its ArduCopter
vocabulary: ``mode guided`` (Copter mode names), ``arm throttle``, ``takeoff 2`` (NAV_TAKEOFF,
param7 = m above home), ``mode land``; it asks for telemetry with REQUEST_DATA_STREAM (the
legacy path). Arming is refused (PreArm) until the mock's EKF has GPS, then accepted. Checked
from what MAVProxy printed and from the mock's own log (state.csv, summary.json, traffic.tlog).
The MAVProxy driver is the PX4 test's (tests/integration/test_mock_mavproxy.py).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import MAVProxy  # noqa: F401  (dev extra; a missing install fails loudly)
import pytest
from test_mock_mavproxy import MavProxy, _received_from_mavproxy

from sitl_mock.testing import MavClient, running_mock

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SPEED = 4.0
PREARM_S = 60.0  # 15 s of wall time at SPEED: MAVProxy is up and has tried to arm by then
ARDUPILOT = 3
CMD_NAV_TAKEOFF, CMD_DO_SET_MODE, CMD_ARM_DISARM = 22, 176, 400


def test_mavproxy_flies_the_ardupilot_mock(tmp_path: Path) -> None:
    mock_log = tmp_path / "mock"
    with running_mock(speed=SPEED, autopilot="ardupilot", prearm_s=PREARM_S,
                      log=str(mock_log)) as mock, \
            MavClient(mock.api_url) as watcher, \
            MavProxy(mock.gcs_url, tmp_path / "mavproxy") as mp:
        mp.expect(r"Detected vehicle 1:1", timeout=20)
        mp.expect(r"Mode STABILIZE")
        mp.send("status HEARTBEAT")
        hb = mp.expect(r"HEARTBEAT \{type : (\d+), autopilot : (\d+)")
        assert (int(hb.group(1)), int(hb.group(2))) == (2, ARDUPILOT)

        # --- before the EKF has GPS: GUIDED needs a position, arming fails with PreArm
        mp.send("mode guided")
        mp.expect(r"Mode change to GUIDED failed: requires position")
        mp.send("arm throttle")
        mp.expect(r"COMMAND_ACK: COMPONENT_ARM_DISARM: FAILED")
        mp.expect(r"PreArm: ")
        assert not mp.seen(r"^ARMED")

        # --- the EKF gets GPS: the same commands now work
        mp.expect(r"EKF3 IMU0 is using GPS", timeout=40)
        mp.send("mode guided")
        mp.expect(r"Mode GUIDED")
        mp.send("arm throttle")
        mp.expect(r"COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED")
        mp.expect(r"^ARMED")
        mp.send("takeoff 2")
        mp.expect(r"COMMAND_ACK: NAV_TAKEOFF: ACCEPTED")
        watcher.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 1900, timeout=20)
        mp.send("mode land")
        mp.expect(r"Mode LAND")
        mp.expect(r"^DISARMED", timeout=30)  # LAND disarms by itself on touchdown
        mavproxy_text = mp.output

    summary = json.loads((mock_log / "summary.json").read_text())
    assert summary["autopilot"] == "ardupilot"
    assert summary["arms"] == 1 and summary["disarms"] == 1, summary
    assert summary["ardupilot"]["takeoffs"] == 1
    assert summary["ardupilot"]["disarms"][-1]["why"] == "landed"
    assert summary["final"]["armed"] is False and summary["final"]["mode"] == "LAND"
    assert summary["final"]["state_enu_flu"][2] == pytest.approx(0.0, abs=0.03)
    assert summary["rejected"].get("handler_errors", 0) == 0, summary["rejected"]

    with open(mock_log / "state.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    modes: list[str] = []
    for r in rows:
        if r["armed"] == "1" and (not modes or modes[-1] != r["mode"]):
            modes.append(r["mode"])
    assert modes == ["GUIDED", "LAND"], modes
    assert float(rows[-1]["z"]) == pytest.approx(0.0, abs=0.03)
    heights = [float(r["z"]) for r in rows if r["mode"] == "GUIDED"]
    assert max(heights) == pytest.approx(2.0, abs=0.1)  # the take-off went to `takeoff 2`
    first_armed = next(float(r["t"]) for r in rows if r["armed"] == "1")
    assert first_armed >= PREARM_S  # nothing armed before the EKF had GPS

    sent = _received_from_mavproxy(mock_log / "traffic.tlog")
    arms = [m for m in sent if m.get_type() == "COMMAND_LONG" and m.command == CMD_ARM_DISARM]
    assert len(arms) >= 2  # the refused attempt and the accepted one
    assert any(m.get_type() == "COMMAND_LONG" and m.command == CMD_NAV_TAKEOFF
               and m.param7 == pytest.approx(2.0) for m in sent)
    assert any(m.get_type() == "REQUEST_DATA_STREAM" for m in sent), mavproxy_text[-2000:]
    mode_msgs = [m for m in sent if m.get_type() == "SET_MODE"
                 or (m.get_type() == "COMMAND_LONG" and m.command == CMD_DO_SET_MODE)]
    assert mode_msgs
