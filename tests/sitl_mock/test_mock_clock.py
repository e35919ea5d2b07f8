"""The mock's clock never jumps: a stalled process freezes the world (like lockstep SITL).

Unit tests drive :class:`sitl_mock.clock.SimClock` and the server's physics sync with a fake
wall clock; the integration test SIGSTOPs the real mock process for 0.5 s wall at --speed 10
while a pymavlink client flies it OFFBOARD, and reads the vehicle's own messages.
"""

from __future__ import annotations

import json
import os
import signal

import pytest

from sitl_mock import vehicle as V
from sitl_mock.clock import MAX_TICK_SIM_S, MIN_TICK_SIM_S, SimClock, tick_bound
from sitl_mock.links import LinkSpec
from sitl_mock.server import MockConfig, MockServer
from sitl_mock.testing import MavClient, running_mock


class FakeWall:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_tick_bound_scales_with_speed_within_limits():
    assert tick_bound(1.0) == MIN_TICK_SIM_S
    assert tick_bound(10.0) == pytest.approx(10.0 * 0.02)
    assert tick_bound(1000.0) == MAX_TICK_SIM_S
    assert MAX_TICK_SIM_S < 0.5  # below the GCS's telemetry timeout, far below COM_OF_LOSS_T


def test_clock_follows_the_wall_at_speed_and_stalls_freeze():
    wall = FakeWall()
    clock = SimClock(10.0, max_tick_s=0.05, now=wall)
    clock.start(0.0)
    t = 0.0
    for _ in range(100):  # 1 ms wall ticks: 10 ms simulated each, no slip
        clock.begin_tick(t)
        wall.t += 0.001
        t = clock.target()
    assert t == pytest.approx(1.0)
    assert clock.slips == 0
    # a 0.5 s wall stall (5 s simulated at 10x): the tick advances only its bound
    clock.begin_tick(t)
    wall.t += 0.5
    t_after = clock.target()
    assert t_after == pytest.approx(t + 0.05)
    assert clock.slips == 1 and clock.slipped_s == pytest.approx(5.0 - 0.05)
    # and the next ticks do not catch up: speed x wall from here on
    clock.begin_tick(t_after)
    wall.t += 0.001
    assert clock.target() == pytest.approx(t_after + 0.01)
    assert clock.wall_until(t_after + 0.03) == pytest.approx(0.002)
    assert clock.wall_elapsed() == pytest.approx(0.601)


def test_clock_rejects_bad_speed():
    with pytest.raises(ValueError, match="speed"):
        SimClock(0.0)


def test_server_stall_freezes_offboard_timers(tmp_path):
    """Server-level, no peers: OFFBOARD with a fresh setpoint, then a 0.5 s wall stall at 10x.
    The world advances one tick's bound, so COM_OF_LOSS_T (1 s) does not expire; with the
    vehicle's own clock continuing by 5 s it would have."""
    wall = FakeWall()
    cfg = MockConfig(links=[LinkSpec("127.0.0.1", 0, "127.0.0.1", 9, "api")], speed=10.0)
    srv = MockServer(cfg)
    try:
        srv.clock = SimClock(10.0, now=wall)
        srv.clock.start(0.0)
        v = srv.vehicle
        assert v.arm()[0] == V.ACCEPTED
        assert v.takeoff(2.0)[0] == V.ACCEPTED

        def tick(dt_wall: float) -> None:
            srv.clock.begin_tick(v.t)
            wall.t += dt_wall
            srv.sync_physics()

        while v.mode != V.MODE_HOLD or v.height < 1.9:
            tick(0.002)
            assert v.t < 60
        sp, _ = v.offer_setpoint(8, 0x05C7, (0, 0, 0), (0, 0, 0), 0.0, 0.0)
        assert sp is not None
        assert v.set_mode(*V.MODE_OFFBOARD)[0] == V.ACCEPTED
        for _ in range(20):  # 0.4 s simulated of streaming at 50 Hz
            tick(0.002)
            v.offer_setpoint(8, 0x05C7, (0, 0, 0), (0, 0, 0), 0.0, 0.0)
        t_before = v.t
        tick(0.5)  # the stall
        assert v.t - t_before <= srv.clock.max_tick_s + v.physics_dt
        assert v.mode == V.MODE_OFFBOARD and not v.counters.failsafes
        v.offer_setpoint(8, 0x05C7, (0, 0, 0), (0, 0, 0), 0.0, 0.0)
        for _ in range(20):
            tick(0.002)
            v.offer_setpoint(8, 0x05C7, (0, 0, 0), (0, 0, 0), 0.0, 0.0)
        assert v.mode == V.MODE_OFFBOARD and not v.counters.failsafes
        assert srv.summary()["time_slips"] == 1
    finally:
        srv.close()


@pytest.mark.integration
def test_sigstop_of_the_mock_freezes_its_world(tmp_path):
    """--speed 10, OFFBOARD on streamed zero-velocity setpoints (before, during and after),
    SIGSTOP the mock for 0.5 s wall (5 s of vehicle time if its clock jumped): LOCAL_POSITION_NED
    time_boot_ms never jumps by more than one tick's bound + one stream period, and the
    vehicle never leaves OFFBOARD (no failsafe: its summary.json says so too)."""
    speed = 10.0
    bound = tick_bound(speed)
    lpn_period = 1.0 / 50.0
    log = tmp_path / "mock"
    # COM_OF_LOSS_T 1.5 s: 0.15 s wall of slack for this test process itself on a busy machine;
    # a clock that jumps (the old mock caught up 2 s) would still trip it
    with running_mock(speed=speed, log=str(log), param=["COM_OF_LOSS_T=1.5"]) as mock, \
            MavClient(mock.gcs_url) as c:
        c.wait_heartbeat(10)
        c.send_heartbeat()
        assert c.set_interval(32, 50.0).result == 0
        assert c.set_interval(0, 20.0).result == 4  # FAILED: PX4 keeps HEARTBEAT at 1 Hz
        assert c.command(400, 1).result == 0
        assert c.command(22, 0, 0, 0, float("nan"), float("nan"), float("nan"), 490.0).result == 0
        c.wait_mode(4, 3, timeout=10)

        def hover() -> None:
            c.send_velocity(8, 0.0, 0.0, 0.0)

        c.stream(0.1, 50, hover)
        assert c.set_mode(6, 0).result == 0
        c.stream(0.2, 50, hover)
        assert c.mode() == (6, 0)
        c.keep = {"LOCAL_POSITION_NED", "HEARTBEAT", "STATUSTEXT"}
        c.received = []
        c.stream(0.5, 50, hover)
        os.kill(mock.pid, signal.SIGSTOP)
        try:
            c.stream(0.5, 50, hover)  # keeps streaming; the datagrams queue in the socket
        finally:
            os.kill(mock.pid, signal.SIGCONT)
        c.stream(1.0, 50, hover)
        c.keep = set()
        received = list(c.received)
    ms = [m.time_boot_ms for m in received if m.get_type() == "LOCAL_POSITION_NED"]
    assert len(ms) > 50
    jumps = [b - a for a, b in zip(ms, ms[1:], strict=False)]
    assert min(jumps) >= 0
    assert max(jumps) <= 1000.0 * (bound + lpn_period) + 2, max(jumps)
    # the wall gap of the stall is not in the vehicle's time: 2 s wall of recording at 10x
    # would be 20 s; it is at least 0.5 s x 10 = 5 s short of that
    assert (ms[-1] - ms[0]) / 1000.0 < 20.0 - 4.0
    modes = [m.custom_mode for m in received
             if m.get_type() == "HEARTBEAT" and m.autopilot == 12]
    assert modes and all(cm == 0x00060000 for cm in modes), sorted(set(modes))
    assert not [m.text for m in received if m.get_type() == "STATUSTEXT"
                and "Failsafe" in str(m.text)]
    summary = json.loads((log / "summary.json").read_text())
    assert summary["failsafes"] == []
    assert summary["time_slips"] >= 1
