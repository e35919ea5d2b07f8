"""``sitl-mock --autopilot ardupilot`` over real UDP, driven with pymavlink: ArduCopter's wire.

Identity and mode encoding, DO_SET_MODE / SET_MODE, the PreArm window, NAV_TAKEOFF, stream
groups (SRn_*, REQUEST_DATA_STREAM, SET_MESSAGE_INTERVAL), no LOCAL_POSITION_NED before the
EKF has GPS, parameters (ArduPilot names, C-cast values), and the PX4 default left as it was.
Rates are measured in the vehicle's own time (``time_boot_ms``), never in wall time.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from mavcommon import ardupilot as ap
from sitl_mock.testing import MavClient, running_mock

pytestmark = pytest.mark.integration

ARDUPILOT = 3
SPEED = 10.0
CMD_NAV_TAKEOFF, CMD_DO_SET_MODE, CMD_ARM, CMD_SET_INTERVAL = 22, 176, 400, 511
LOCAL_POSITION_NED, EXTENDED_SYS_STATE = 32, 245
FAILED = 4
PREARM_BIT = 0x10000000  # MAV_SYS_STATUS_PREARM_CHECK


def _hb(c: MavClient, cond=None, timeout: float = 5.0):  # noqa: ANN001, ANN202 - test helper
    return c.wait("HEARTBEAT", lambda m: m.autopilot == ARDUPILOT and (cond is None or cond(m)),
                  timeout)


def _boot_ms_of(c: MavClient, mtype: str, wall_s: float) -> list[int]:
    """time_boot_ms of every ``mtype`` received during ``wall_s`` wall seconds."""
    out: list[int] = []
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        m = c.pump(0.05)
        if m is not None and m.get_type() == mtype:
            out.append(int(m.time_boot_ms))
    return out


def _rate_hz(stamps_ms: list[int]) -> float:
    """Stream rate from the median spacing of consecutive ``time_boot_ms`` (a message the
    loop could not send on time under CPU starvation does not bias it)."""
    assert len(stamps_ms) >= 3, stamps_ms
    gaps = sorted(b - a for a, b in zip(stamps_ms, stamps_ms[1:], strict=False))
    return 1000.0 / gaps[len(gaps) // 2]


def test_prearm_window_identity_modes_and_takeoff(tmp_path: Path) -> None:
    log = tmp_path / "log"
    with running_mock(speed=SPEED, autopilot="ardupilot", prearm_s=40, log=str(log)) as mock, \
            MavClient(mock.gcs_url) as c:
        hb = _hb(c, timeout=10)
        assert (hb.type, hb.base_mode, hb.custom_mode) == (2, 0x51, ap.STABILIZE)
        c.send_heartbeat()
        # before the EKF has GPS: arming FAILED with PreArm texts, GUIDED refused, no position
        ack = c.command(CMD_ARM, 1)
        assert ack.result == FAILED
        c.drain(0.3)
        assert any(t.startswith("PreArm: ") for t in c.statustexts)
        assert c.command(CMD_DO_SET_MODE, 1, ap.GUIDED).result == FAILED
        c.drain(0.3)
        assert "Mode change to GUIDED failed: requires position" in c.statustexts
        assert "LOCAL_POSITION_NED" not in c.latest
        assert c.set_interval(LOCAL_POSITION_NED, 20).result == 0  # accepted, just not sent
        assert c.command(512, LOCAL_POSITION_NED).result == 0  # REQUEST_MESSAGE: likewise
        assert c.command(410).result == 0  # GET_HOME_POSITION: no home before GPS
        c.drain(0.5)
        assert "LOCAL_POSITION_NED" not in c.latest
        assert c.wait("GPS_RAW_INT", timeout=3).fix_type == 1  # no fix yet
        assert not c.wait("SYS_STATUS", timeout=3).onboard_control_sensors_health & PREARM_BIT
        # the EKF gets GPS at 40 s of vehicle time
        c.wait("STATUSTEXT", lambda m: "is using GPS" in m.text, timeout=15)
        assert c.wait("GPS_RAW_INT", timeout=3).fix_type == 3
        assert c.wait("SYS_STATUS", timeout=3).onboard_control_sensors_health & PREARM_BIT
        assert "HOME_POSITION" not in c.latest
        lp = c.wait("LOCAL_POSITION_NED", timeout=3)
        assert lp.time_boot_ms >= 40000
        assert c.command(410).result == 0
        c.wait("HOME_POSITION", timeout=3)
        assert c.command(CMD_DO_SET_MODE, 1, ap.GUIDED).result == 0
        _hb(c, lambda m: m.custom_mode == ap.GUIDED and m.base_mode == 0x59)
        assert c.command(CMD_ARM, 1).result == 0
        _hb(c, lambda m: m.base_mode == 0xD9)
        assert c.command(CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0).result == 0
        c.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 1900, timeout=10)
        # SET_MODE message (pymavlink's set_mode for ArduPilot) -> LOITER
        c.mav.set_mode_send(1, 1, ap.LOITER)  # GUIDED flag: pos_control runs
        _hb(c, lambda m: m.custom_mode == ap.LOITER and m.base_mode == 0xD9)
        # LAND: touchdown and disarm by itself
        assert c.command(CMD_DO_SET_MODE, 1, ap.LAND).result == 0
        _hb(c, lambda m: m.custom_mode == ap.LAND and not m.base_mode & 0x80, timeout=15)
    summary = json.loads((log / "summary.json").read_text())
    assert summary["autopilot"] == "ardupilot"
    assert summary["final"]["mode"] == "LAND" and not summary["final"]["armed"]
    assert summary["ardupilot"]["ekf_ready_t"] == pytest.approx(40.0, abs=0.01)
    assert summary["ardupilot"]["takeoffs"] == 1
    assert summary["ardupilot"]["disarms"][-1]["why"] == "landed"


def test_streams_start_slow_and_follow_requests() -> None:
    with running_mock(speed=4, autopilot="ardupilot", prearm_s=0) as mock, \
            MavClient(mock.gcs_url) as c:
        _hb(c, timeout=10)
        c.drain(0.5)
        # defaults: SR1_POSITION 2 Hz; EXTENDED_SYS_STATE only on request
        assert _rate_hz(_boot_ms_of(c, "LOCAL_POSITION_NED", 2.0)) == pytest.approx(2.0, abs=0.1)
        assert "EXTENDED_SYS_STATE" not in c.latest
        # SET_MESSAGE_INTERVAL: one message at 50 Hz
        assert c.set_interval(LOCAL_POSITION_NED, 25).result == 0
        c.drain(0.2)
        assert _rate_hz(_boot_ms_of(c, "LOCAL_POSITION_NED", 1.0)) == pytest.approx(25, abs=1)
        assert c.set_interval(EXTENDED_SYS_STATE, 5).result == 0
        ess = c.wait("EXTENDED_SYS_STATE", timeout=2)
        assert ess.landed_state == 1  # ON_GROUND
        # REQUEST_DATA_STREAM (MAVProxy's way): POSITION group to 10 Hz sets SR1_POSITION
        c.mav.request_data_stream_send(1, 1, 6, 10, 1)
        c.drain(0.2)
        assert _rate_hz(_boot_ms_of(c, "GLOBAL_POSITION_INT", 1.0)) == pytest.approx(10, abs=0.5)
        # ... but LOCAL_POSITION_NED keeps its explicit 25 Hz
        assert _rate_hz(_boot_ms_of(c, "LOCAL_POSITION_NED", 1.0)) == pytest.approx(25, abs=1)
        c.mav.param_request_read_send(1, 1, b"SR1_POSITION", -1)
        pv = c.wait("PARAM_VALUE", lambda m: m.param_id == "SR1_POSITION", timeout=3)
        assert pv.param_value == 10.0
        # stop_stream on ALL: every group of this link to 0
        c.mav.request_data_stream_send(1, 1, 0, 0, 0)
        c.drain(0.3)
        c.latest.pop("VFR_HUD", None)
        c.drain(0.5)
        assert "VFR_HUD" not in c.latest
        assert "LOCAL_POSITION_NED" in c.latest  # still explicit


def test_parameters_have_ardupilot_names_and_c_cast_values() -> None:
    with running_mock(speed=SPEED, autopilot="ardupilot", prearm_s=0) as mock, \
            MavClient(mock.gcs_url) as c:
        _hb(c, timeout=10)
        c.mav.param_request_list_send(1, 1)
        values: dict[str, tuple[float, int]] = {}
        count = None
        end = time.monotonic() + 10
        while time.monotonic() < end and (count is None or len(values) < count):
            m = c.pump(0.2)
            if m is not None and m.get_type() == "PARAM_VALUE":
                values[m.param_id] = (m.param_value, m.param_type)
                count = m.param_count
        assert count is not None and len(values) == count
        assert values["GUID_TIMEOUT"] == (3.0, 9)
        assert values["DISARM_DELAY"] == (10.0, 2)  # INT8 sent as its value, not bytewise
        assert values["SYSID_THISMAV"][0] == 1.0
        for name in ("WPNAV_SPEED", "LAND_SPEED", "SR0_POSITION", "SR1_EXTRA1", "MOCK_UMAX_X"):
            assert name in values
        assert not any(n.startswith(("MPC_", "COM_", "NAV_", "MIS_")) for n in values)
        c.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 1.0, 9)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "GUID_TIMEOUT").param_value == 1.0
        c.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 7.0, 9)  # range 0.1..5: refused
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "GUID_TIMEOUT").param_value == 1.0
        c.mav.param_set_send(1, 1, b"DISARM_DELAY", 4.0, 4)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "DISARM_DELAY").param_value == 4.0


def test_px4_stays_the_default() -> None:
    with running_mock(speed=SPEED) as mock, MavClient(mock.gcs_url) as c:
        hb = c.wait_heartbeat(10)
        assert hb.autopilot == 12
        c.mav.param_request_read_send(1, 1, b"GUID_TIMEOUT", -1)
        c.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
        pv = c.wait("PARAM_VALUE", timeout=3)
        assert pv.param_id == "COM_OF_LOSS_T"
