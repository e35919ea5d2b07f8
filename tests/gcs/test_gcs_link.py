"""gcs.link against a scripted pymavlink peer over 127.0.0.1 (no mock process needed).

The peer plays a PX4-like vehicle: it sends HEARTBEATs, answers commands as the test script
says (including PX4's several ACKs and its ACCEPTED-but-no-mode-change quirk) and records what
the GCS sent.
"""

from __future__ import annotations

import hashlib
import os
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from gcs.link import (  # noqa: E402
    MODE_HOLD,
    MODE_OFFBOARD,
    SIGNING_ERROR_NO_KEY,
    LinkError,
    VehicleLink,
    load_signing_key,
    px4_custom_mode,
    px4_mode_name,
)
from gcs.safety import Limits, SafetyMonitor  # noqa: E402
from sitl_mock.testing import held_udp_port  # noqa: E402

mavlink = mavutil.mavlink
HOLD_MODE = 0x03040000  # PX4 facts note: Hold
OFFBOARD_MODE = 0x00060000


class FakeVehicle:
    """A pymavlink peer sending to the GCS port, like PX4 to 14540."""

    def __init__(self, gcs_port: int, signing_key: bytes | None = None) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{gcs_port}", source_system=1, source_component=1, dialect="common"
        )
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.custom_mode = HOLD_MODE
        self.base_mode = 0x1D
        self.received: list = []
        self.ack_script: dict[int, list[int]] = {}  # command -> results to send
        self.accept_modes = True
        self.heartbeats_on = True
        self.reject_unsigned = False
        #: LOCAL_POSITION_NED x, y, z, vx, vy, vz to send (NED m, m/s)
        self.lpn_values: tuple[float, ...] = (1.0, 2.0, -3.0, 0.1, 0.2, -0.3)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.t0 = time.monotonic()
        self.threads = [
            threading.Thread(target=self._tx, daemon=True),
            threading.Thread(target=self._rx, daemon=True),
        ]
        for t in self.threads:
            t.start()

    def boot_ms(self) -> int:
        return int((time.monotonic() - self.t0) * 1000)

    def _tx(self) -> None:
        n = 0
        while not self._stop.is_set():
            with self._lock:
                if n % 5 == 0:
                    # a GCS-type heartbeat from another component must be ignored by the link
                    self.conn.mav.srcComponent = 190
                    self.conn.mav.heartbeat_send(
                        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                    )
                    self.conn.mav.srcComponent = 1
                if self.heartbeats_on and n % 5 == 0:
                    self.conn.mav.heartbeat_send(
                        mavlink.MAV_TYPE_QUADROTOR,
                        mavlink.MAV_AUTOPILOT_PX4,
                        self.base_mode,
                        self.custom_mode,
                        3,
                    )
                if self.heartbeats_on:
                    self.conn.mav.local_position_ned_send(self.boot_ms(), *self.lpn_values)
                    self.conn.mav.attitude_send(self.boot_ms(), 0, 0, 0.5, 0, 0, 0.1)
            n += 1
            time.sleep(0.02)

    def _rx(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                msg = self.conn.recv_match(blocking=False)
            if msg is None:
                time.sleep(0.005)
                continue
            if msg.get_type() == "BAD_DATA":
                continue
            self.received.append(msg)
            if msg.get_type() == "COMMAND_LONG":
                signed = bool(msg._header.incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED)
                if self.reject_unsigned and not signed:
                    continue
                results = self.ack_script.get(msg.command, [mavlink.MAV_RESULT_ACCEPTED])
                with self._lock:
                    for r in results:
                        self.conn.mav.command_ack_send(msg.command, r)
                if msg.command == mavlink.MAV_CMD_DO_SET_MODE and self.accept_modes:
                    self.custom_mode = px4_custom_mode(int(msg.param2), int(msg.param3))

    def of_type(self, mtype: str) -> list:
        return [m for m in list(self.received) if m.get_type() == mtype]

    def close(self) -> None:
        self._stop.set()
        for t in self.threads:
            t.join(timeout=2)
        self.conn.close()


@pytest.fixture
def pair(tmp_path):
    port = held_udp_port()
    events: list[tuple[str, str]] = []
    link = VehicleLink(
        f"udpin:127.0.0.1:{port}",
        tlog_path=tmp_path / "t.tlog",
        heartbeat_timeout_s=0.6,
        on_event=lambda k, m, d: events.append((k, m)),
    )
    link.start()
    veh = FakeVehicle(port)
    link.wait_heartbeat(5.0)
    yield link, veh, events, tmp_path / "t.tlog"
    veh.close()
    link.close()


def test_px4_mode_names_from_the_facts_note():
    assert px4_mode_name(OFFBOARD_MODE) == "OFFBOARD"
    assert px4_mode_name(HOLD_MODE) == "AUTO.LOITER"
    assert px4_mode_name(0x06040000) == "AUTO.LAND"
    assert px4_custom_mode(*MODE_OFFBOARD) == OFFBOARD_MODE
    assert px4_custom_mode(*MODE_HOLD) == HOLD_MODE


def test_signing_key_is_sha256_of_the_passphrase(tmp_path):
    f = tmp_path / "key.txt"
    f.write_text("correct horse battery staple\n")
    assert load_signing_key(f) == hashlib.sha256(b"correct horse battery staple").digest()
    empty = tmp_path / "empty.txt"
    empty.write_text("\n")
    with pytest.raises(LinkError):
        load_signing_key(empty)
    with pytest.raises(LinkError):
        load_signing_key(tmp_path / "missing.txt")


def test_detects_vehicle_ignores_gcs_heartbeats_and_sends_its_own(pair):
    link, veh, _events, _ = pair
    st = link.telemetry()
    assert (st.vehicle_sysid, st.vehicle_compid) == (1, 1)
    assert st.autopilot_name == "PX4" and st.mode_name == "AUTO.LOITER"
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline and not veh.of_type("HEARTBEAT"):
        time.sleep(0.05)
    hb = veh.of_type("HEARTBEAT")[0]
    assert hb.type == mavlink.MAV_TYPE_GCS and hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID
    assert hb.get_srcSystem() == 255


def test_state_is_converted_to_enu_flu(pair):
    link, _veh, _, _ = pair
    st = link.wait_for(lambda s: s.has_state(), 3.0)
    assert st is not None
    x = st.state_enu()
    # NED (1, 2, -3) -> ENU (2, 1, 3); yaw 0.5 rad CW from north -> pi/2 - 0.5 CCW from east
    np.testing.assert_allclose(x[0:3], [2.0, 1.0, 3.0])
    assert x[3] == pytest.approx(np.pi / 2 - 0.5)
    assert x[7] == pytest.approx(-0.1)
    # world velocity NED (0.1, 0.2, -0.3) = ENU (0.2, 0.1, 0.3); body speed is preserved
    assert np.linalg.norm(x[4:6]) == pytest.approx(np.hypot(0.1, 0.2))
    assert x[6] == pytest.approx(0.3)
    assert st.vehicle_time_ms is not None and st.lpn_time_ms is not None


def test_several_acks_in_progress_then_accepted(pair):
    link, veh, _, _ = pair
    veh.ack_script[mavlink.MAV_CMD_SET_MESSAGE_INTERVAL] = [
        mavlink.MAV_RESULT_IN_PROGRESS,
        mavlink.MAV_RESULT_ACCEPTED,
        mavlink.MAV_RESULT_ACCEPTED,
    ]
    res = link.set_message_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE, 50.0)
    assert res.accepted and res.acks[0] == mavlink.MAV_RESULT_IN_PROGRESS
    cmd = veh.of_type("COMMAND_LONG")[-1]
    assert cmd.param1 == mavlink.MAVLINK_MSG_ID_ATTITUDE and cmd.param2 == pytest.approx(20000.0)


def test_denied_command_is_reported(pair):
    link, veh, _, _ = pair
    veh.ack_script[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] = [mavlink.MAV_RESULT_DENIED]
    ok, res = link.arm(True, timeout_wall_s=0.5)
    assert not ok and res.result_name == "DENIED"


def test_mode_change_is_confirmed_from_heartbeat_not_from_the_ack(pair):
    link, veh, events, _ = pair
    ok, res = link.set_mode(MODE_OFFBOARD, timeout_wall_s=2.0)
    assert ok and res.accepted and link.telemetry().mode_name == "OFFBOARD"
    assert any(k == "mode" and "OFFBOARD" in m for k, m in events)
    # PX4 quirk: ACCEPTED, but the vehicle stays where it is
    veh.accept_modes = False
    ok, res = link.set_mode(MODE_HOLD, timeout_wall_s=0.6)
    assert res.accepted and not ok
    assert link.telemetry().mode_name == "OFFBOARD"


def test_body_velocity_setpoint_on_the_wire(pair):
    link, veh, _, _ = pair
    link.send_body_velocity_setpoint(np.array([1.0, 0.5, -0.2, 0.3]))
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline and not veh.of_type("SET_POSITION_TARGET_LOCAL_NED"):
        time.sleep(0.02)
    sp = veh.of_type("SET_POSITION_TARGET_LOCAL_NED")[0]
    assert sp.coordinate_frame == 8 and sp.type_mask == 1479
    # FLU forward 1, left 0.5, up -0.2, CCW 0.3 -> FRD forward 1, right -0.5, down 0.2, CW -0.3
    assert (sp.vx, sp.vy, sp.vz, sp.yaw_rate) == pytest.approx((1.0, -0.5, 0.2, -0.3))
    assert (sp.target_system, sp.target_component) == (1, 1)


def test_heartbeat_timeout_and_recovery(pair):
    link, veh, events, _ = pair
    assert link.set_message_interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 40.0).accepted

    def n_interval_cmds() -> int:
        return len([m for m in veh.of_type("COMMAND_LONG") if m.command == 511])

    n0 = n_interval_cmds()
    veh.heartbeats_on = False
    assert link.wait_for(lambda s: s.link_lost, 3.0) is not None
    veh.heartbeats_on = True
    assert link.wait_for(lambda s: not s.link_lost, 3.0) is not None
    kinds = [k for k, _ in events]
    assert kinds.index("link_lost") < kinds.index("link_regained")
    # after the reconnection the telemetry streams are requested again
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline and n_interval_cmds() == n0:
        time.sleep(0.05)
    assert n_interval_cmds() > n0


def test_tlog_holds_both_directions(pair):
    link, veh, _, tlog = pair
    link.send_body_velocity_setpoint(np.array([0.1, 0.0, 0.0, 0.0]))
    time.sleep(0.3)
    link.close()
    log = mavutil.mavlink_connection(str(tlog), dialect="common")
    from_gcs, from_vehicle = set(), set()
    while True:
        m = log.recv_match()
        if m is None:
            break
        (from_gcs if m.get_srcSystem() == 255 else from_vehicle).add(m.get_type())
    assert {"HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED"} <= from_gcs
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE"} <= from_vehicle


def test_signed_vehicle_without_our_key_gives_a_clear_error(tmp_path):
    port = held_udp_port()
    link = VehicleLink(f"udpin:127.0.0.1:{port}")
    link.start()
    veh = FakeVehicle(port, signing_key=hashlib.sha256(b"secret").digest())
    veh.reject_unsigned = True
    try:
        link.wait_heartbeat(5.0)
        with pytest.raises(LinkError, match="check --signing-key") as exc:
            link.command_long(
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (30.0, 20000.0), timeout_wall_s=0.2, retries=1
            )
        assert str(exc.value) == SIGNING_ERROR_NO_KEY
    finally:
        veh.close()
        link.close()


def test_signed_both_sides_commands_work(tmp_path):
    key = hashlib.sha256(b"secret").digest()
    port = held_udp_port()
    link = VehicleLink(f"udpin:127.0.0.1:{port}", signing_key=key)
    link.start()
    veh = FakeVehicle(port, signing_key=key)
    veh.reject_unsigned = True
    try:
        link.wait_heartbeat(5.0)
        res = link.command_long(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (30.0, 20000.0), timeout_wall_s=0.5
        )
        assert res.accepted
    finally:
        veh.close()
        link.close()


def test_no_vehicle_gives_a_clear_error():
    link = VehicleLink(f"udpin:127.0.0.1:{held_udp_port()}")
    link.start()
    try:
        with pytest.raises(LinkError, match="no vehicle HEARTBEAT"):
            link.wait_heartbeat(0.3)
    finally:
        link.close()


def test_in_progress_only_is_not_resent(pair):
    link, veh, _, _ = pair
    veh.ack_script[mavlink.MAV_CMD_NAV_TAKEOFF] = [mavlink.MAV_RESULT_IN_PROGRESS]
    n_before = len([m for m in veh.of_type("COMMAND_LONG") if m.command == 22])
    res = link.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, timeout_wall_s=0.2, retries=3)
    assert res.result == mavlink.MAV_RESULT_IN_PROGRESS and not res.accepted
    time.sleep(0.2)
    sent = [m for m in veh.of_type("COMMAND_LONG") if m.command == 22]
    assert len(sent) - n_before == 1  # waited, did not send the command again


def test_unanswered_command_is_retried_with_confirmation(pair):
    link, veh, _, _ = pair
    veh.ack_script[mavlink.MAV_CMD_NAV_LAND] = []  # never answered
    res = link.command_long(mavlink.MAV_CMD_NAV_LAND, timeout_wall_s=0.1, retries=2)
    assert res.result is None and res.attempts == 3
    time.sleep(0.2)
    conf = [m.confirmation for m in veh.of_type("COMMAND_LONG") if m.command == 21]
    assert conf == [0, 1, 2]


def test_wait_position_returns_a_later_position_sample_or_times_out(pair):
    link, _veh, _, _ = pair
    st0 = link.wait_for(lambda s: s.has_state(), 3.0)
    assert st0 is not None and st0.lpn_time_ms is not None
    after = st0.lpn_time_ms + 100  # the peer's clock: 5 samples later
    st = link.wait_position(after, 3.0)
    assert st is not None and st.lpn_time_ms >= after
    assert st.pos_ned == pytest.approx((1.0, 2.0, -3.0))
    assert st.yaw_ned == pytest.approx(0.5)  # ATTITUDE is still part of the state
    # a sample that will not come in time: None, not a stale state
    assert link.wait_position(st.lpn_time_ms + 10**9, 0.2) is None


def test_setpoints_sent_while_receiving_arrive_intact_and_in_sequence(pair):
    """The receive thread decodes without the send lock (unsigned link): sends from two
    threads at once while frames come in must still leave as valid frames, one sequence."""
    link, veh, _, _ = pair
    n_each = 50  # 100 datagrams: well within a loopback socket buffer
    m0 = link.telemetry().messages

    def burst() -> None:
        for i in range(n_each):
            link.send_body_velocity_setpoint(np.array([0.001 * i, 0.0, 0.0, 0.0]))

    threads = [threading.Thread(target=burst) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=10)
    deadline = time.monotonic() + 5
    while (
        time.monotonic() < deadline
        and len(veh.of_type("SET_POSITION_TARGET_LOCAL_NED")) < 2 * n_each
    ):
        time.sleep(0.02)
    assert len(veh.of_type("SET_POSITION_TARGET_LOCAL_NED")) == 2 * n_each
    ours = [m for m in list(veh.received) if m.get_srcSystem() == 255]
    seqs = [m.get_seq() for m in ours]
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False)), seqs
    assert link.telemetry().messages > m0  # and the link kept receiving meanwhile


def test_hostile_position_is_not_applied_and_the_state_goes_stale(pair):
    """NaN in LOCAL_POSITION_NED from a vehicle that otherwise looks healthy: the state keeps
    its last valid values (finite), the messages are counted and reported, the state's age
    grows past the safety monitor's telemetry timeout; valid telemetry then recovers it."""
    link, veh, events, _ = pair
    assert link.wait_for(lambda s: s.has_state(), 3.0) is not None
    veh.lpn_values = (float("nan"), 2.0, -3.0, 0.1, 0.2, -0.3)
    assert link.wait_for(lambda s: s.invalid_count >= 50, 8.0) is not None
    st = link.telemetry()
    assert st.invalid_reason == "LOCAL_POSITION_NED: x = nan"
    assert st.pos_ned == pytest.approx((1.0, 2.0, -3.0))
    assert np.all(np.isfinite(st.state_enu()))
    age_v, age_w = st.state_age(time.monotonic())
    assert age_v >= 0.6 and age_w >= 0.6  # ATTITUDE keeps coming: vehicle time moves on
    limits = Limits(
        u_max=np.ones(4),
        geofence_min=-np.ones(3) * 100,
        geofence_max=np.ones(3) * 100,
        max_altitude=100.0,
        max_tracking_error=10.0,
        telemetry_timeout_s=0.5,
    )
    assert SafetyMonitor(limits, 1.0).is_stale(age_v, age_w)
    reported = [m for k, m in events if k == "telemetry_invalid"]
    assert 1 <= len(reported) <= 4 and "x = nan" in reported[0]  # rate-limited, not per frame
    n_bad = st.invalid_count
    veh.lpn_values = (4.0, 2.0, -3.0, 0.0, 0.0, 0.0)
    st = link.wait_for(lambda s: s.pos_ned is not None and s.pos_ned[0] == 4.0, 3.0)
    assert st is not None
    assert not SafetyMonitor(limits, 1.0).is_stale(*st.state_age(time.monotonic()))
    assert st.invalid_count <= n_bad + 3  # only frames already in flight
