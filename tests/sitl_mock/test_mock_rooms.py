"""The mock's rooms without a running process: PX4 dialect, stream schedules, latency queue.

Expected values are PX4's wire facts (HEARTBEAT base_mode 0x1d | 0x80 armed, custom_mode
``(main << 16) | (sub << 24)``: OFFBOARD 0x00060000, Hold 0x03040000) and MAVLink's
SET_MESSAGE_INTERVAL semantics, not the code's own tables.
"""

from __future__ import annotations

import numpy as np

from controller.model import QuadModel
from sitl_mock import vehicle as V
from sitl_mock.links import LinkSet, LinkSpec
from sitl_mock.params import ParamStore
from sitl_mock.px4 import Px4Dialect
from sitl_mock.telemetry import LOCAL_POSITION_NED, due_messages, next_due, set_interval


def _vehicle() -> V.Vehicle:
    return V.Vehicle(QuadModel(), ParamStore())


def test_px4_heartbeat_fields():
    d, v = Px4Dialect(), _vehicle()
    assert d.autopilot == 12
    assert d.heartbeat(v) == (0x1D, 0x03040000, 3)  # Hold, disarmed, STANDBY
    assert d.mode_name(v) == "AUTO.LOITER"
    assert v.arm()[0] == V.ACCEPTED
    assert d.heartbeat(v) == (0x9D, 0x03040000, 4)  # SAFETY_ARMED, ACTIVE


def test_px4_do_set_mode_rules_and_ack_quirk():
    d, v = Px4Dialect(), _vehicle()
    # no custom-mode flag: unsupported; non-finite main/sub: denied
    assert d.do_set_mode(v, 0, 6, 0)[0] == V.UNSUPPORTED
    assert d.do_set_mode(v, 1, float("nan"), 0)[0] == V.DENIED
    # OFFBOARD without a setpoint: PX4 ACKs ACCEPTED (MOCK_ACK_QUIRK=1) but stays in Hold
    result, reason = d.do_set_mode(v, 1, 6, 0)
    assert result == V.ACCEPTED and "not available" in reason and d.heartbeat(v)[1] == 0x03040000
    v.params.set("MOCK_ACK_QUIRK", 0)
    assert d.do_set_mode(v, 1, 6, 0)[0] == V.DENIED
    # one fresh setpoint is enough (PX4 checks its age only)
    assert v.offer_setpoint(8, 0x05C7, (0, 0, 0), (0, 0, 0), 0.0, 0.0)[0] is not None
    assert d.do_set_mode(v, 1, 6, 0) == (V.ACCEPTED, "")
    assert d.heartbeat(v)[1] == 0x00060000
    # SET_MODE message: custom_mode word decoded the same way
    d.set_mode_message(v, 1, 0x03040000)
    assert d.mode_name(v) == "AUTO.LOITER"


def test_setpoint_freshness_is_com_of_loss_t():
    v = _vehicle()
    v.params.set("COM_OF_LOSS_T", 1.0)
    assert not v.setpoint_fresh()
    v.offer_setpoint(8, 0x05C7, (0, 0, 0), (0, 0, 0), 0.0, 0.0)
    v.t += 1.0
    assert v.setpoint_fresh()
    v.t += 0.01
    assert not v.setpoint_fresh()


def _linkset(latency_s: float = 0.0) -> LinkSet:
    counts: dict[str, int] = {}

    def count(key: str) -> None:
        counts[key] = counts.get(key, 0) + 1

    specs = [LinkSpec("127.0.0.1", 0, "127.0.0.1", 9, "gcs")]
    return LinkSet(specs, 1, lambda _kind: {LOCAL_POSITION_NED: 50.0}, count,
                   np.random.default_rng(0), latency_s=latency_s)


def test_stream_schedule_has_no_catch_up_burst_and_honours_intervals():
    ls = _linkset()
    try:
        link = ls.links[0]
        assert due_messages(link, 0.0) == [LOCAL_POSITION_NED]
        assert due_messages(link, 0.01) == []
        assert due_messages(link, 0.02) == [LOCAL_POSITION_NED]
        # far behind (a late tick): one message, then one period on from now
        assert due_messages(link, 1.0) == [LOCAL_POSITION_NED]
        assert due_messages(link, 1.0) == []
        assert next_due(ls.links) == 1.02
        set_interval(link, LOCAL_POSITION_NED, 100_000, 1.0)  # 10 Hz
        assert due_messages(link, 1.0) == [LOCAL_POSITION_NED]
        assert due_messages(link, 1.05) == [] and due_messages(link, 1.1) == [LOCAL_POSITION_NED]
        set_interval(link, LOCAL_POSITION_NED, -1, 2.0)  # off
        assert due_messages(link, 5.0) == [] and next_due(ls.links) is None
        set_interval(link, LOCAL_POSITION_NED, 0, 5.0)  # back to the default 50 Hz
        assert link.intervals[LOCAL_POSITION_NED] == 0.02
    finally:
        ls.close()


def test_latency_queue_is_simulated_time():
    ls = _linkset(latency_s=0.15)
    try:
        link = ls.links[0]
        assert ls.accept(link, b"x", ("127.0.0.1", 5), t_sim=10.0) is False  # queued
        assert ls.next_release() == 10.15
        assert ls.release(10.1) == []  # however much wall time passes
        assert ls.release(10.15) == [(link, b"x", ("127.0.0.1", 5))]
    finally:
        ls.close()
