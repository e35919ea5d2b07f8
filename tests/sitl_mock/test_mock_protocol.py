"""sitl-mock over real loopback UDP with pymavlink as the peer: commands, modes, frames,
failsafes, u_max witness, signing, parameters, speed-up and the log files.

Physics checks compare against the closed-form first-order response of the default model
(tau = 0.5 s fwd/left, 1/3 s up, 0.2 s yaw; gain 1): from rest, a step command c gives
v(t) = c (1 - exp(-t/tau)) and x(t) = c (t - tau (1 - exp(-t/tau))).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import pytest

from sitl_mock.testing import MavClient, running_mock

pytestmark = pytest.mark.integration

HOLD = (4, 3)
OFFBOARD = (6, 0)
LAND = (4, 6)
TAKEOFF = (4, 2)
LPN = 32  # LOCAL_POSITION_NED
#: Tests that are not about offboard loss give the stream 3 s simulated (0.6 s wall at 5x) of
#: slack, so that a scheduling hiccup of the test process on a busy machine is no failsafe.
SLACK = "COM_OF_LOSS_T=3"
TAU_XY = 0.5
TAU_YAW = 0.2
MASK_VEL_YAWRATE = 0x05C7
MASK_VEL_YAW = 0x09C7


def first_order_x(c: float, t: float, tau: float) -> float:
    """Distance covered (m) t s after a step command c (m/s) from rest."""
    return c * (t - tau * (1.0 - math.exp(-t / tau))) if t > 0 else 0.0


def connect(mock, key: bytes | None = None, rate_lpn: float = 50.0) -> MavClient:
    c = MavClient(mock.gcs_url, key=key)
    c.wait_heartbeat(10)
    c.send_heartbeat()
    assert c.set_interval(LPN, rate_lpn).result == 0
    # HEARTBEAT stays at PX4's 1 Hz: PX4 answers a HEARTBEAT interval FAILED
    assert c.set_interval(0, 20.0).result == 4
    return c


def take_off(c: MavClient, alt: float = 2.0) -> None:
    """Arm, NAV_TAKEOFF, wait until AUTO.TAKEOFF has handed over to Hold at ``alt``."""
    assert c.command(400, 1).result == 0
    assert c.command(22, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + alt).result == 0
    c.wait_mode(*HOLD, timeout=10)
    lpn = c.wait("LOCAL_POSITION_NED", timeout=2)
    assert lpn.z == pytest.approx(-alt, abs=0.1)


def enter_offboard(c: MavClient, send, rate_hz: float = 50.0, pre_s: float = 0.5) -> None:
    """Stream ``send`` for ``pre_s`` wall s, switch to OFFBOARD and confirm from HEARTBEAT."""
    c.stream(pre_s, rate_hz, send)
    assert c.set_mode(*OFFBOARD).result == 0
    deadline = time.monotonic() + 3.0
    retry = time.monotonic() + 0.5
    while c.mode() != OFFBOARD:
        assert time.monotonic() < deadline, "OFFBOARD not confirmed by HEARTBEAT"
        c.stream(0.05, rate_hz, send)
        if time.monotonic() > retry:  # the ACK alone proves nothing (PX4): ask again
            c.set_mode(*OFFBOARD)
            retry = time.monotonic() + 0.5


def record(c: MavClient, duration: float, rate_hz: float, send) -> list:
    """Stream ``send`` and return the LOCAL_POSITION_NED messages received meanwhile."""
    c.keep = {"LOCAL_POSITION_NED", "ATTITUDE"}
    c.received = []
    c.stream(duration, rate_hz, send)
    c.keep = set()
    return list(c.received)


def lpn_only(msgs: list) -> list:
    return [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]


# ----------------------------------------------------------------------------- identity


def test_identity_autopilot_version_and_unknown_command():
    with running_mock(speed=5, sysid=7) as mock, MavClient(mock.gcs_url, target_system=7) as c:
        hb = c.wait_heartbeat(10)
        assert hb.get_srcSystem() == 7 and hb.get_srcComponent() == 1
        assert (hb.type, hb.autopilot, hb.base_mode, hb.system_status) == (2, 12, 0x1D, 3)
        assert hb.custom_mode == 0x03040000  # Hold
        assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 frame
        for cmd, params in ((512, (148,)), (520, (1,))):
            ack = c.command(cmd, *params)
            assert ack.result == 0
            av = c.wait("AUTOPILOT_VERSION", timeout=3)
            caps = av.capabilities
            for bit in (2, 4, 8, 128, 8192):  # PARAM_FLOAT MISSION_INT COMMAND_INT SPT MAVLINK2
                assert caps & bit, f"capability bit {bit} missing"
        assert c.command(31337).result == 3  # UNSUPPORTED
        assert c.command(512, 99999).result == 3
        # PX4 refuses a HEARTBEAT interval (mavlink_receiver.cpp: PX4_ERROR -> FAILED); as PX4
        # SITL a70a5583931d answered the station (docs/sitl.md); other streams are settable
        assert c.command(511, 0, 500000).result == 4
        assert c.command(511, 1, 500000).result == 0
        ack = c.command(512, 242)  # HOME_POSITION on request
        assert ack.result == 0
        home = c.wait("HOME_POSITION", timeout=3)
        assert home.latitude == pytest.approx(473977420, abs=2)
        assert home.altitude == 488000
        # GLOBAL_POSITION_INT from flat earth at home
        gp = c.wait("GLOBAL_POSITION_INT", timeout=3)
        assert gp.lat == pytest.approx(473977420, abs=2) and gp.relative_alt == 0
        # SYS_STATUS: sensors present/enabled/healthy incl. pre-arm check
        ss = c.wait("SYS_STATUS", timeout=3)
        for f in ("onboard_control_sensors_present", "onboard_control_sensors_enabled",
                  "onboard_control_sensors_health"):
            assert getattr(ss, f) & 0x10000027 == 0x10000027


# ----------------------------------------------------------------------------- commands


def test_arm_disarm_takeoff_land_and_acks():
    with running_mock(speed=5) as mock, connect(mock) as c:
        assert not c.armed()
        ess = c.wait("EXTENDED_SYS_STATE", timeout=3)
        assert ess.landed_state == 1  # ON_GROUND
        ack = c.command(400, 1)
        assert ack.result == 0
        c.wait("HEARTBEAT", lambda m: m.base_mode & 0x80 and m.system_status == 4, 3)
        # COMMAND_INT form of NAV_TAKEOFF: z = altitude AMSL
        ack = c.command_int(22, z=488.0 + 3.0)
        assert ack.result == 0
        c.wait_mode(*TAKEOFF, timeout=3)
        c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == 3, 3)  # TAKEOFF
        c.wait_mode(*HOLD, timeout=10)
        c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == 2, 3)  # IN_AIR
        z = c.wait("LOCAL_POSITION_NED", timeout=2).z
        assert z == pytest.approx(-3.0, abs=0.1)
        # disarm refused in the air (DENIED + STATUSTEXT), vehicle stays armed
        ack = c.command(400, 0)
        assert ack.result == 2
        c.wait("STATUSTEXT", lambda m: "Disarming denied" in m.text, 3)
        assert c.armed()
        # land: descends, touches down, disarms by itself (COM_DISARM_LAND = 2 s)
        assert c.command(21).result == 0
        c.wait_mode(*LAND, timeout=3)
        c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == 4, 3)  # LANDING
        c.wait("HEARTBEAT", lambda m: not m.base_mode & 0x80, timeout=10)
        assert c.wait("LOCAL_POSITION_NED", timeout=2).z == pytest.approx(0.0, abs=0.02)
        c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == 1, 3)
        # PX4 (SITL a70a5583931d, tests/fixtures/sitl): back in Hold once landed and disarmed
        c.wait_mode(*HOLD, timeout=3)
        # PX4 quirk: arming refused in AUTO.LAND; fine after switching to Hold
        assert c.set_mode(*LAND).result == 0
        c.wait_mode(*LAND, timeout=3)
        assert c.command(400, 1).result == 2
        assert c.set_mode(*HOLD).result == 0
        c.wait_mode(*HOLD, timeout=3)
        assert c.command(400, 1).result == 0
        # forced disarm always accepted
        assert c.command(400, 0, 21196).result == 0
        c.wait("HEARTBEAT", lambda m: not m.base_mode & 0x80, timeout=3)


def test_preflight_auto_disarm_and_rtl():
    with running_mock(speed=10, param=["COM_DISARM_PRFLT=3", "RTL_RETURN_ALT=4", SLACK]) as mock, \
            connect(mock) as c:
        assert c.command(400, 1).result == 0
        c.wait("HEARTBEAT", lambda m: m.base_mode & 0x80, 3)
        c.wait("STATUSTEXT", lambda m: "no takeoff" in m.text, timeout=5)
        c.wait("HEARTBEAT", lambda m: not m.base_mode & 0x80, 3)
        take_off(c, 2.0)
        # move away in offboard, then RTL: climbs to 4 m, flies home, lands, disarms
        enter_offboard(c, lambda: c.send_velocity(1, 1.0, 0.0, 0.0))
        c.stream(0.5, 50, lambda: c.send_velocity(1, 1.0, 0.0, 0.0))
        assert c.command(20).result == 0
        c.wait_mode(4, 5, timeout=3)
        top = c.wait("LOCAL_POSITION_NED", lambda m: m.z < -3.9, timeout=10)
        assert top.x > 1.0
        c.wait("HEARTBEAT", lambda m: not m.base_mode & 0x80, timeout=15)
        end = c.wait("LOCAL_POSITION_NED", timeout=2)
        assert math.hypot(end.x, end.y) < 0.6 and end.z == pytest.approx(0.0, abs=0.02)


# ----------------------------------------------------------------------------- offboard


def test_offboard_needs_a_fresh_setpoint_not_a_stream():
    """PX4's commander (offboardCheck.cpp) allows OFFBOARD iff the last setpoint is younger than
    COM_OF_LOSS_T (1 s): none, or one 2.5 s old, is refused; ONE fresh setpoint is enough."""
    with running_mock(speed=5) as mock, connect(mock) as c:
        take_off(c, 2.0)
        ack = c.set_mode(*OFFBOARD)
        # PX4 ACKs this with ACCEPTED but stays in Hold (MOCK_ACK_QUIRK = 1, the default)
        assert ack.result == 0
        c.wait("STATUSTEXT", lambda m: "Offboard is currently not available" in m.text, 3)
        c.drain(0.3)
        assert c.mode() == HOLD
        c.wait_mode(*HOLD, timeout=2)
        # with MOCK_ACK_QUIRK = 0 the refusal is an honest DENIED
        c.mav.param_set_send(1, 1, b"MOCK_ACK_QUIRK", 0.0, 6)
        c.wait("PARAM_VALUE", lambda m: m.param_id == "MOCK_ACK_QUIRK", 3)
        # a single setpoint, then 0.5 s wall = 2.5 s simulated > COM_OF_LOSS_T: stale, refused
        c.send_velocity(8, 0, 0, 0)
        c.drain(0.5)
        assert c.set_mode(*OFFBOARD).result == 2
        c.drain(0.2)
        assert c.mode() == HOLD
        # one fresh setpoint, switch at once (MAVSDK's sequence): accepted
        c.send_velocity(8, 0, 0, 0)
        assert c.set_mode(*OFFBOARD).result == 0
        c.stream(0.2, 50, lambda: c.send_velocity(8, 0, 0, 0))
        c.wait_mode(*OFFBOARD, timeout=2)


@pytest.mark.slow
def test_body_and_local_frames_move_the_right_way():
    """Start heading: ENU yaw 0 (facing east) = NED yaw +90 deg. Hand-worked expectations:
    BODY_NED forward -> east (+y NED), BODY_NED right -> south (-x NED),
    LOCAL_NED vx -> north whatever the heading; after turning to NED yaw 0 (north, ENU 90 deg),
    BODY_NED forward -> north."""
    with running_mock(speed=5, param=[SLACK]) as mock, connect(mock) as c:
        take_off(c, 2.0)
        att = c.wait("ATTITUDE", timeout=2)
        assert att.yaw == pytest.approx(math.pi / 2, abs=1e-3)
        fwd = lambda: c.send_velocity(8, 1.0, 0.0, 0.0)  # noqa: E731
        c.keep = {"LOCAL_POSITION_NED"}
        c.received = []
        enter_offboard(c, fwd)
        msgs = lpn_only(c.received + record(c, 1.2, 50, fwd))  # ~6 s simulated
        # first-order response: t0 from the first sample past 0.5 m/s (v = 1 - e^{-(t-t0)/tau}),
        # then every other sample must follow the same curve
        half = next(m for m in msgs if m.vy >= 0.5)
        t0 = half.time_boot_ms / 1000.0 + TAU_XY * math.log(1.0 - half.vy)
        y0 = None
        for m in msgs:
            t = m.time_boot_ms / 1000.0 - t0
            if t < 0:
                y0 = m.y
                continue
            assert m.vy == pytest.approx(1.0 - math.exp(-t / TAU_XY), abs=0.03)
            assert abs(m.vx) < 0.01 and abs(m.vz) < 0.01
        assert y0 is not None
        last = msgs[-1]
        t_last = last.time_boot_ms / 1000.0 - t0
        assert last.y - y0 == pytest.approx(first_order_x(1.0, t_last, TAU_XY), abs=0.08)

        # BODY_NED right while facing east -> south (NED -x), steady 1 m/s
        right = lambda: c.send_velocity(8, 0.0, 1.0, 0.0)  # noqa: E731
        msgs = lpn_only(record(c, 1.0, 50, right))
        assert msgs[-1].vx == pytest.approx(-1.0, abs=0.03)
        assert abs(msgs[-1].vy) < 0.03
        # BODY_NED down 0.5 -> z grows (NED down)
        down = lambda: c.send_velocity(8, 0.0, 0.0, 0.5)  # noqa: E731
        msgs = lpn_only(record(c, 0.6, 50, down))
        assert msgs[-1].vz == pytest.approx(0.5, abs=0.03)
        # LOCAL_NED vx = 1 -> north (NED +x) although the nose points east
        north = lambda: c.send_velocity(1, 1.0, 0.0, 0.0)  # noqa: E731
        msgs = lpn_only(record(c, 1.0, 50, north))
        assert msgs[-1].vx == pytest.approx(1.0, abs=0.03) and abs(msgs[-1].vy) < 0.03
        # turn to NED yaw 0 with an absolute-yaw LOCAL_NED setpoint, zero velocity
        face_n = lambda: c.send_velocity(1, 0, 0, 0, type_mask=MASK_VEL_YAW, yaw=0.0)  # noqa: E731
        record(c, 1.0, 50, face_n)
        att = c.wait("ATTITUDE", timeout=2)
        assert att.yaw == pytest.approx(0.0, abs=0.02)
        # now body forward is north
        msgs = lpn_only(record(c, 1.0, 50, fwd))
        assert msgs[-1].vx == pytest.approx(1.0, abs=0.03) and abs(msgs[-1].vy) < 0.03
        # yaw-rate setpoint (CW in NED): yaw angle follows the first-order integral
        hold = lambda: c.send_velocity(8, 0.0, 0.0, 0.0)  # noqa: E731
        record(c, 0.6, 50, hold)
        a0 = c.wait("ATTITUDE", timeout=2)
        spin = lambda: c.send_velocity(8, 0.0, 0.0, 0.0, yaw_rate=0.5)  # noqa: E731
        att_msgs = [m for m in record(c, 0.8, 50, spin) if m.get_type() == "ATTITUDE"]
        assert att_msgs[-1].yawspeed == pytest.approx(0.5, abs=0.02)
        turned = att_msgs[-1].yaw - a0.yaw
        t_spin = (att_msgs[-1].time_boot_ms - a0.time_boot_ms) / 1000.0
        # the step started between a0 and the first spin sample: bound by both ends
        t_first = (att_msgs[0].time_boot_ms - a0.time_boot_ms) / 1000.0
        lo = first_order_x(0.5, t_spin - t_first - 0.1, TAU_YAW)
        hi = first_order_x(0.5, t_spin, TAU_YAW)
        assert lo - 0.02 <= turned <= hi + 0.02


def test_unsupported_frames_and_masks_are_dropped_not_half_applied():
    with running_mock(speed=5, param=[SLACK]) as mock, connect(mock) as c:
        take_off(c, 2.0)
        hover = lambda: c.send_velocity(8, 0.0, 0.0, 0.0)  # noqa: E731
        enter_offboard(c, hover)
        record(c, 0.4, 50, hover)
        before = c.wait("LOCAL_POSITION_NED", timeout=2)
        # frames 9 (BODY_OFFSET_NED) and 12 (BODY_FRD) and an acceleration mask: each would
        # command 1 m/s; interleaved with valid zero-velocity setpoints, so the stream lives
        def bad():
            c.send_velocity(9, 1.0, 0.0, 0.0)
            c.send_velocity(12, 1.0, 0.0, 0.0)
            c.send_velocity(8, 1.0, 0.0, 0.0, type_mask=0x0C07)  # accelerations "used"
            c.send_velocity(1, 1.0, 0.0, 0.0, type_mask=0x05C3)  # z position "used" only
            hover()

        record(c, 1.0, 50, bad)
        after = c.wait("LOCAL_POSITION_NED", timeout=2)
        assert abs(after.x - before.x) < 0.02 and abs(after.y - before.y) < 0.02
        assert c.mode() == OFFBOARD
        texts = " | ".join(c.statustexts)
        assert "coordinate frame 9 unsupported" in texts
        assert "coordinate frame 12 unsupported" in texts
        assert "type_mask" in texts


def test_offboard_loss_failsafe_timing_and_param_change():
    """Mode leaves OFFBOARD between COM_OF_LOSS_T and COM_OF_LOSS_T + 1 s (simulated) after
    the last setpoint; Hold then turns into Land after FS_HOLD_LAND_T. A PARAM_SET of
    COM_OF_LOSS_T changes the timing."""
    with running_mock(speed=5, param=["FS_HOLD_LAND_T=2"]) as mock, connect(mock) as c:
        take_off(c, 2.0)
        for loss_t in (1.0, 2.5):
            if loss_t != 1.0:
                c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", loss_t, 9)
                pv = c.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T", 3)
                assert pv.param_value == pytest.approx(loss_t)
                assert c.set_mode(*HOLD).result == 0
                c.wait_mode(*HOLD, timeout=3)
            hover = lambda: c.send_velocity(8, 0.0, 0.0, 0.0)  # noqa: E731
            enter_offboard(c, hover)
            c.stream(0.3, 50, hover)
            hover()
            t_sent = time.monotonic()
            last_t = c.wait("LOCAL_POSITION_NED", timeout=1).time_boot_ms / 1000.0
            # the setpoint was sent before this sample was received: last_t bounds it above
            t_lpn = last_t
            hb = None
            deadline = t_sent + 10
            while time.monotonic() < deadline:
                m = c.pump(0.2)
                if m is None:
                    continue
                if m.get_type() == "LOCAL_POSITION_NED":
                    t_lpn = m.time_boot_ms / 1000.0
                if m.get_type() == "HEARTBEAT" and m.custom_mode != 0x00060000:
                    hb = m
                    break
            assert hb is not None, "no failsafe mode change"
            assert hb.custom_mode == 0x03040000  # Hold (COM_OBL_RC_ACT 0 without RC)
            delay = t_lpn - last_t
            assert loss_t - 0.1 <= delay <= loss_t + 1.0, delay
            c.drain(0.1)
            assert any("offboard lost" in t for t in c.statustexts)
        # FS_HOLD_LAND_T = 2 s: the failsafe Hold becomes Land
        c.wait_mode(*LAND, timeout=3)


def test_umax_monitor_clamps_counts_and_reports(tmp_path):
    with running_mock(speed=5, log=str(tmp_path), u_max="1.0,0.8,0.5,0.6",
                      param=[SLACK]) as mock:
        with connect(mock) as c:
            take_off(c, 2.0)
            too_fast = lambda: c.send_velocity(8, 3.0, -2.0, 0.0)  # noqa: E731  fwd 3, left 2
            enter_offboard(c, too_fast)
            msgs = lpn_only(record(c, 1.2, 50, too_fast))
            # facing east: forward = +y NED (clamped to 1.0), left = +x NED (clamped to 0.8)
            assert msgs[-1].vy == pytest.approx(1.0, abs=0.02)
            assert msgs[-1].vx == pytest.approx(0.8, abs=0.02)
            assert any("u_max exceeded (fwd,left)" in t for t in c.statustexts)
        assert mock.stop() == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    umax = summary["umax"]
    assert umax["limit"] == pytest.approx([1.0, 0.8, 0.5, 0.6])
    assert umax["violations"] >= 30
    assert umax["violations_per_axis"]["fwd"] == umax["violations"]
    assert umax["violations_per_axis"]["left"] == umax["violations"]
    assert umax["violations_per_axis"]["up"] == 0
    assert umax["worst_excess"][0] == pytest.approx(2.0, abs=1e-6)
    assert umax["worst_excess"][1] == pytest.approx(1.2, abs=1e-6)
    rows = (tmp_path / "setpoints.csv").read_text().splitlines()
    clamped = [r for r in rows[1:] if r.split(",")[16] == "1"]
    assert len(clamped) == umax["violations"]


# ----------------------------------------------------------------------------- signing


def test_signing(tmp_path):
    from mavcommon.signing import key_from_passphrase, load_signing_key

    key_file = tmp_path / "key.txt"
    key_file.write_text("correct horse battery staple\n")
    key = load_signing_key(key_file)
    assert key == key_from_passphrase("correct horse battery staple") and len(key) == 32
    wrong = key_from_passphrase("wrong passphrase")
    log = tmp_path / "log"
    with running_mock(speed=5, signing_key=str(key_file), log=str(log),
                      param=["COM_DISARM_PRFLT=-1"]) as mock:
        c = MavClient(mock.gcs_url, key=key)
        try:
            hb = c.wait_heartbeat(10)
            assert hb.get_signed(), "the mock signs its own messages"
            assert c.command(400, 1).result == 0  # signed command: accepted
            c.wait("HEARTBEAT", lambda m: m.base_mode & 0x80, 3)
            # unsigned: heartbeats accepted, commands silently rejected
            c.conn.disable_signing()
            c.conn.mav.signing.allow_unsigned_callback = None
            for _ in range(3):
                c.send_heartbeat()
            for _ in range(4):
                c.mav.command_long_send(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
            with pytest.raises(AssertionError):
                c.wait("COMMAND_ACK", timeout=1.0)
            # wrong key: rejected too
            c.conn.setup_signing(wrong, sign_outgoing=True,
                                 allow_unsigned_callback=lambda _m, _i: True)
            for _ in range(5):
                c.mav.command_long_send(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
            with pytest.raises(AssertionError):
                c.wait("COMMAND_ACK", timeout=1.0)
            c.drain(0.3)
            assert c.armed(), "a rejected disarm must not act"
            # right key again: accepted
            c.conn.setup_signing(key, sign_outgoing=True)
            assert c.command(400, 0, 21196).result == 0
        finally:
            c.close()
        assert mock.stop() == 0
    summary = json.loads((log / "summary.json").read_text())
    assert summary["signing_rejections"] == {"unsigned": 4, "bad_signature": 5}


# ----------------------------------------------------------------------------- parameters


def test_parameter_protocol():
    with running_mock(speed=5) as mock, connect(mock) as c:
        c.mav.param_request_list_send(1, 1)
        values = {}
        count = None
        end = time.monotonic() + 5
        while time.monotonic() < end and (count is None or len(values) < count):
            m = c.pump(0.2)
            if m is not None and m.get_type() == "PARAM_VALUE":
                count = m.param_count
                values[m.param_index] = m
        assert count is not None and len(values) == count >= 30
        names = {m.param_id for m in values.values()}
        assert len(names) == count
        for need in ("MPC_XY_VEL_MAX", "MPC_TKO_SPEED", "MPC_LAND_SPEED", "MIS_TAKEOFF_ALT",
                     "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_LAND", "COM_DISARM_PRFLT",
                     "NAV_DLL_ACT", "COM_DL_LOSS_T", "MOCK_TAU_X", "MOCK_UMAX_YAW"):
            assert need in names
        # read by id and by index
        c.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
        m = c.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T", 3)
        assert m.param_value == pytest.approx(1.0) and m.param_type == 9
        idx = m.param_index
        c.mav.param_request_read_send(1, 1, b"", idx)
        assert c.wait("PARAM_VALUE", lambda m: m.param_index == idx, 3).param_id == "COM_OF_LOSS_T"
        # set a float, echo
        c.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 3.5, 9)
        m = c.wait("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT", 3)
        assert m.param_value == pytest.approx(3.5)
        # int params are bytewise (PX4): NAV_DLL_ACT = 2
        import struct

        wire = struct.unpack("<f", struct.pack("<i", 2))[0]
        c.mav.param_set_send(1, 1, b"NAV_DLL_ACT", wire, 6)
        m = c.wait("PARAM_VALUE", lambda m: m.param_id == "NAV_DLL_ACT", 3)
        assert m.param_type == 6
        assert struct.unpack("<i", struct.pack("<f", m.param_value))[0] == 2
        # out of range: refused, old value echoed, STATUSTEXT says why
        c.mav.param_set_send(1, 1, b"MPC_TKO_SPEED", 99.0, 9)
        m = c.wait("PARAM_VALUE", lambda m: m.param_id == "MPC_TKO_SPEED", 3)
        assert m.param_value == pytest.approx(1.5)
        c.wait("STATUSTEXT", lambda m: "MPC_TKO_SPEED" in m.text, 2)
        # the new MIS_TAKEOFF_ALT changes the behaviour: NAV_TAKEOFF with NaN altitude
        assert c.command(400, 1).result == 0
        assert c.command(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan).result == 0
        c.wait_mode(*HOLD, timeout=10)
        assert c.wait("LOCAL_POSITION_NED", timeout=2).z == pytest.approx(-3.5, abs=0.1)
        # COMMAND_INT in MAV_FRAME_GLOBAL_RELATIVE_ALT (3): z is metres above home
        assert c.command_int(22, z=5.0, frame=3).result == 0
        c.wait_mode(*TAKEOFF, timeout=3)
        c.wait_mode(*HOLD, timeout=10)
        assert c.wait("LOCAL_POSITION_NED", timeout=2).z == pytest.approx(-5.0, abs=0.1)


# ----------------------------------------------------------------------------- speed, log


def _stream_until(c: MavClient, t_sim: float, send, rate_hz: float = 100.0) -> list:
    """Stream ``send`` until a LOCAL_POSITION_NED stamped >= ``t_sim`` (s) arrives; returns
    the LOCAL_POSITION_NED received meanwhile. Phases are defined in simulated time, so a
    stall of the test process only makes a phase longer in wall time."""
    c.keep = {"LOCAL_POSITION_NED"}
    c.received = []
    deadline = time.monotonic() + 30.0
    while c.latest["LOCAL_POSITION_NED"].time_boot_ms / 1000.0 < t_sim:
        assert time.monotonic() < deadline, f"simulated time {t_sim} s not reached"
        c.stream(0.02, rate_hz, send)
    c.keep = set()
    return list(c.received)


def _steady(samples: list, after_s: float) -> list:
    """Samples at least ``after_s`` simulated s after the first (the lag has died out)."""
    t_first = samples[0].time_boot_ms / 1000.0
    out = [m for m in samples if m.time_boot_ms / 1000.0 >= t_first + after_s]
    assert len(out) >= 2, f"too few LOCAL_POSITION_NED samples in steady state: {len(out)}"
    return out


@pytest.mark.slow
def test_speed20_sixty_second_flight(tmp_path):
    """60 s of simulated flight at --speed 20: take off, 25 s body-forward at 0.8 m/s facing
    east, turn to north (absolute yaw setpoint), 25 s body-forward again, land. In steady
    state the displacement between two samples must be 0.8 m/s times their time difference.

    The client streams at 100 Hz wall (5 Hz simulated), thins the GCS link's telemetry so
    pymavlink keeps up, and sets COM_OF_LOSS_T = 10 s (0.5 s wall) so that a scheduling
    hiccup of the test process is not an offboard loss."""
    with running_mock(speed=20, log=str(tmp_path), param=["COM_OF_LOSS_T=10"]) as mock, \
            connect(mock, rate_lpn=10) as c:
        for msg_id in (1, 2, 24, 30, 31, 33, 74, 141, 147, 242, 245):
            assert c.set_interval(msg_id, 0).result == 0
        assert c.set_interval(0, 2.0).result == 4  # FAILED, as PX4: HEARTBEAT stays at 1 Hz
        wall0 = time.monotonic()
        sim0 = c.wait("LOCAL_POSITION_NED", timeout=2).time_boot_ms / 1000.0
        take_off(c, 2.0)
        fwd = lambda: c.send_velocity(8, 0.8, 0.0, 0.0)  # noqa: E731
        enter_offboard(c, fwd, rate_hz=100, pre_s=0.1)
        now = lambda: c.latest["LOCAL_POSITION_NED"].time_boot_ms / 1000.0  # noqa: E731
        east = _steady(_stream_until(c, now() + 25.0, fwd), 4.0)  # facing east: fwd is +y
        a, b = east[0], east[-1]
        dt = (b.time_boot_ms - a.time_boot_ms) / 1000.0
        assert dt > 10.0
        assert b.y - a.y == pytest.approx(0.8 * dt, abs=0.02)
        assert abs(b.x - a.x) < 0.01 and all(m.vy == pytest.approx(0.8, abs=0.005) for m in east)
        turn = lambda: c.send_velocity(1, 0, 0, 0, type_mask=MASK_VEL_YAW, yaw=0.0)  # noqa: E731
        stopped = _stream_until(c, now() + 5.0, turn)[-1]
        assert abs(stopped.vx) < 0.02 and abs(stopped.vy) < 0.02
        north = _steady(_stream_until(c, now() + 25.0, fwd), 4.0)  # facing north: fwd is +x
        a, b = north[0], north[-1]
        dt = (b.time_boot_ms - a.time_boot_ms) / 1000.0
        assert dt > 10.0
        assert b.x - a.x == pytest.approx(0.8 * dt, abs=0.02)
        assert abs(b.y - a.y) < 0.01 and all(m.vx == pytest.approx(0.8, abs=0.005) for m in north)
        assert c.mode() == OFFBOARD
        assert c.command(21).result == 0
        c.wait("HEARTBEAT", lambda m: not m.base_mode & 0x80, timeout=10)
        sim1 = c.wait("LOCAL_POSITION_NED", timeout=2).time_boot_ms / 1000.0
        wall = time.monotonic() - wall0
        assert sim1 - sim0 >= 60.0
        # loose on purpose (the machine may be shared): 20x nominal, > 4x required
        assert (sim1 - sim0) / wall > 4.0, f"{sim1 - sim0:.1f} s simulated in {wall:.1f} s"
        print(f"speed 20: {sim1 - sim0:.1f} s simulated in {wall:.2f} s wall")
        assert mock.stop() == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["speed"] == 20 and summary["umax"]["violations"] == 0
    assert summary["failsafes"] == []


def test_log_files_readable(tmp_path):
    from pymavlink import mavutil

    with running_mock(speed=5, log=str(tmp_path), param=[SLACK]) as mock, connect(mock) as c:
        take_off(c, 1.0)
        enter_offboard(c, lambda: c.send_velocity(8, 0.5, 0.0, 0.0))
        c.stream(0.4, 50, lambda: c.send_velocity(8, 0.5, 0.0, 0.0))
        time.sleep(1.2)  # periodic flush: files have data while the process runs
        assert (tmp_path / "summary.json").exists()
        assert len((tmp_path / "state.csv").read_text().splitlines()) > 10
        assert mock.stop() == 0
    state = (tmp_path / "state.csv").read_text().splitlines()
    header = state[0].split(",")
    assert header[:9] == ["t", "x", "y", "z", "psi", "u", "v", "w", "r"]
    ts = [float(r.split(",")[0]) for r in state[1:]]
    assert all(b > a for a, b in zip(ts, ts[1:], strict=False))
    assert 1 / 60 < (ts[-1] - ts[0]) / (len(ts) - 1) < 1 / 40  # 50 Hz simulated
    summary = json.loads((tmp_path / "summary.json").read_text())
    sp_rows = (tmp_path / "setpoints.csv").read_text().splitlines()[1:]
    assert len(sp_rows) == summary["setpoints_accepted"] > 10
    tlog = mavutil.mavlink_connection(str(tmp_path / "traffic.tlog"), dialect="common")
    types: dict[str, int] = {}
    last_ts = 0.0
    while True:
        m = tlog.recv_match()
        if m is None:
            break
        types[m.get_type()] = types.get(m.get_type(), 0) + 1
        assert m._timestamp >= last_ts
        last_ts = m._timestamp
    tlog.close()
    assert types.get("HEARTBEAT", 0) > 2
    assert types.get("SET_POSITION_TARGET_LOCAL_NED", 0) == summary["setpoints_accepted"]
    assert types.get("COMMAND_ACK", 0) >= 3


def test_killed_process_leaves_log_data(tmp_path):
    with running_mock(speed=5, log=str(tmp_path)) as mock:
        time.sleep(1.5)
        mock.process.kill()
        mock.process.wait(5)
    assert len((tmp_path / "state.csv").read_text().splitlines()) > 10
    assert json.loads((tmp_path / "summary.json").read_text())["sim_time_s"] > 1.0
    assert (tmp_path / "traffic.tlog").stat().st_size > 100


def test_fixture_with_options(sitl_mock):
    with MavClient(sitl_mock.gcs_url) as c:
        assert c.wait_heartbeat(10).autopilot == 12
    assert sitl_mock.alive() and sitl_mock.pid > 0


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--loss", "2"], "--loss"),
        (["--out", "udp:localhost"], "--out"),
        (["--wind", "1,2"], "--wind"),
        (["--param", "NOPE=1"], "NOPE"),
        (["--signing-key", "/nonexistent/key"], "--signing-key"),
        (["--tau", "0.5,0.5,-1,0.2"], "tau"),
    ],
)
def test_cli_rejects_bad_options_with_a_clear_message(args, needle):
    r = subprocess.run([sys.executable, "-m", "sitl_mock", *args], capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 2
    assert needle in r.stderr


def test_handle_reports_endpoints_and_stderr(tmp_path):
    with running_mock(speed=2, log=str(tmp_path / "run")) as mock:
        assert mock.gcs_url == f"udpin:127.0.0.1:{mock.gcs_port}"
        assert mock.mavsdk_url == f"udpin://127.0.0.1:{mock.api_port}"
        assert mock.log_dir == tmp_path / "run"
        line = mock.read_stderr()
        assert f"127.0.0.1:{mock.gcs_listen_port}->127.0.0.1:{mock.gcs_port}" in line
        assert mock.stop() == 0
        assert not mock.alive()
    assert (tmp_path / "run" / "stderr.txt").read_text().startswith("sitl-mock: sysid 1")
