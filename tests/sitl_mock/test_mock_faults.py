"""sitl-mock's plant and link options, checked from outside over loopback with pymavlink:
--mission / --tau (model), --mismatch, --wind, --gust, --noise, --loss, --latency-ms,
GCS-link loss (NAV_DLL_ACT) and LOCAL_NED position setpoints.

Expected values come from the first-order model v_dot = (gain * u - v) / tau by hand."""

from __future__ import annotations

import json
import math
import statistics
import time

import pytest

from sitl_mock.testing import MavClient, running_mock

pytestmark = pytest.mark.integration

HOLD, OFFBOARD, LAND = (4, 3), (6, 0), (4, 6)
#: Offboard-loss slack (3 s simulated) so a stall of the test process is no failsafe.
SLACK = "COM_OF_LOSS_T=3"


def connect(mock, rate_lpn: float = 50.0) -> MavClient:
    c = MavClient(mock.gcs_url)
    c.wait_heartbeat(10)
    c.send_heartbeat()
    assert c.set_interval(32, rate_lpn).result == 0
    assert c.set_interval(0, 20.0).result == 4  # FAILED, as PX4: HEARTBEAT stays at 1 Hz
    return c


def hover_offboard(c: MavClient, alt: float = 2.0) -> None:
    """Arm, take off to ``alt``, enter OFFBOARD streaming zero body velocity."""
    assert c.command(400, 1).result == 0
    assert c.command(22, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + alt).result == 0
    c.wait_mode(*HOLD, timeout=15)
    zero = lambda: c.send_velocity(8, 0.0, 0.0, 0.0)  # noqa: E731
    c.stream(0.4, 50, zero)
    c.set_mode(*OFFBOARD)
    deadline = time.monotonic() + 3
    while c.mode() != OFFBOARD:
        assert time.monotonic() < deadline
        c.stream(0.1, 50, zero)
        c.set_mode(*OFFBOARD)


def step_response(c: MavClient, vx_fwd: float, duration: float) -> list:
    """Stream a body-forward step and return LOCAL_POSITION_NED received meanwhile."""
    c.keep = {"LOCAL_POSITION_NED"}
    c.received = []
    c.stream(duration, 50, lambda: c.send_velocity(8, vx_fwd, 0.0, 0.0))
    c.keep = set()
    return list(c.received)


def fitted_tau(samples: list, c_ss: float, axis: str = "vy") -> float:
    """Time constant from two points of a first-order step response from rest:
    v = c (1 - e^{-(t - t0)/tau})  =>  tau = (t2 - t1) / ln((c - v1) / (c - v2))."""
    s1 = next(m for m in samples if getattr(m, axis) >= 0.3 * c_ss)
    s2 = next(m for m in samples if getattr(m, axis) >= 0.8 * c_ss)
    v1, v2 = getattr(s1, axis), getattr(s2, axis)
    return (s2.time_boot_ms - s1.time_boot_ms) / 1000.0 / math.log((c_ss - v1) / (c_ss - v2))


def test_mission_vehicle_table_sets_the_model(tmp_path):
    mission = tmp_path / "m.toml"
    mission.write_text(
        'name = "slow"\n[vehicle]\ntau = [1.0, 0.5, 0.333, 0.2]\ngain = [0.8, 1, 1, 1]\n'
        'u_max = [1.5, 1, 1, 1]\ntakeoff_altitude = 2.0\n'
        '[trajectory]\ntype = "hover"\nposition = [0, 0, 2]\n[plan]\nduration = 5\n'
    )
    with running_mock(speed=5, mission=str(mission), param=[SLACK]) as mock, connect(mock) as c:
        c.mav.param_request_read_send(1, 1, b"MOCK_TAU_X", -1)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "MOCK_TAU_X").param_value == \
            pytest.approx(1.0, abs=1e-6)
        hover_offboard(c)  # takeoff_altitude from the mission (NAV_TAKEOFF gives 2 m too)
        msgs = step_response(c, 1.0, 1.6)  # 8 s simulated
        # steady state = gain * u = 0.8 m/s; time constant 1.0 s
        assert msgs[-1].vy == pytest.approx(0.8, abs=0.01)
        assert fitted_tau(msgs, 0.8) == pytest.approx(1.0, rel=0.03)


def test_mismatch_makes_the_true_plant_faster():
    with running_mock(speed=5, mismatch=1.0, param=[SLACK]) as mock, connect(mock) as c:
        hover_offboard(c)
        msgs = step_response(c, 1.0, 0.8)
        # S and F doubled: tau 0.5 -> 0.25 s, same steady-state gain
        assert fitted_tau(msgs, 1.0) == pytest.approx(0.25, rel=0.05)
        assert msgs[-1].vy == pytest.approx(1.0, abs=0.01)


@pytest.mark.slow
def test_wind_is_a_velocity_disturbance():
    # wind 0.5 m/s towards north (ENU y): with a zero body-velocity command the vehicle
    # drifts north at 0.5 m/s in steady state; Hold's position loop rejects it
    with running_mock(speed=5, wind=(0.0, 0.5, 0.0), param=[SLACK]) as mock, connect(mock) as c:
        hover_offboard(c)
        msgs = step_response(c, 0.0, 1.0)
        assert msgs[-1].vx == pytest.approx(0.5, abs=0.01)  # NED x = north
        assert abs(msgs[-1].vy) < 0.01
        assert c.set_mode(*HOLD).result == 0
        c.wait_mode(*HOLD, timeout=3)
        c.drain(2.0)  # 10 s simulated of Hold
        vel = c.wait("LOCAL_POSITION_NED", timeout=2)
        assert abs(vel.vx) < 0.05


@pytest.mark.slow
def test_gust_and_noise_statistics():
    with running_mock(speed=5, gust=0.5, noise=0.2, seed=3) as mock, connect(mock) as c:
        # on the ground, disarmed: the true state is exactly zero, so the spread of the
        # reported position is the telemetry noise alone
        c.keep = {"LOCAL_POSITION_NED"}
        c.drain(1.5)
        xs = [m.x for m in c.received]
        assert len(xs) > 100
        assert statistics.pstdev(xs) == pytest.approx(0.2, rel=0.2)
        assert abs(statistics.fmean(xs)) < 0.06
    with running_mock(speed=5, gust=0.5, seed=3, param=[SLACK]) as mock, connect(mock) as c:
        hover_offboard(c)
        msgs = step_response(c, 0.0, 2.0)  # 10 s simulated hovering in gusts
        speeds = [math.hypot(m.vx, m.vy) for m in msgs]
        assert max(speeds) > 0.05  # gusts move the vehicle (Ornstein-Uhlenbeck, sigma 0.5)
        assert max(speeds) < 3.0


def test_loss_drops_a_fraction_of_datagrams(tmp_path):
    with running_mock(speed=5, loss=0.3, seed=11, log=str(tmp_path)) as mock:
        c = MavClient(mock.gcs_url)
        try:
            c.wait_heartbeat(10)
            c.keep = {"LOCAL_POSITION_NED"}
            c.drain(2.0)  # 10 s simulated at the default 30 Hz
            got = len(c.received)
        finally:
            c.close()
        assert mock.stop() == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    dropped = summary["rejected"]["dropped_out_loss"]
    sent = summary["tx_messages"]
    assert dropped / (dropped + sent) == pytest.approx(0.3, abs=0.03)
    assert got > 30  # the link still carries telemetry (the rate itself depends on load)


def test_latency_delays_replies():
    with running_mock(speed=1, latency_ms=150) as mock, MavClient(mock.gcs_url) as c:
        c.wait_heartbeat(10)
        c.drain(0.3)
        t0 = time.monotonic()
        ack = c.command(512, 148, timeout=5)
        rtt = time.monotonic() - t0
        assert ack.result == 0
        assert rtt >= 0.3  # 150 ms each way (simulated = wall at speed 1)


def test_gcs_link_loss_failsafe():
    # NAV_DLL_ACT = 3 (Land) after COM_DL_LOSS_T = 2 s without GCS heartbeats
    with running_mock(speed=5, param=["NAV_DLL_ACT=3", "COM_DL_LOSS_T=2"]) as mock, \
            connect(mock) as c:
        assert c.command(400, 1).result == 0
        assert c.command(22, 0, 0, 0, math.nan, math.nan, math.nan, 490.0).result == 0
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:  # keep the link alive for 10 s simulated
            c.send_heartbeat()
            c.drain(0.1)
        assert c.mode() == HOLD
        c.wait_mode(*LAND, timeout=3)  # 2 s simulated = 0.4 s wall after the last one
        assert any("GCS link lost" in t for t in c.statustexts)
    # default NAV_DLL_ACT = 0: only a STATUSTEXT
    with running_mock(speed=5, param=["COM_DL_LOSS_T=1"]) as mock, connect(mock) as c:
        assert c.command(400, 1).result == 0
        assert c.command(22, 0, 0, 0, math.nan, math.nan, math.nan, 490.0).result == 0
        c.wait("STATUSTEXT", lambda m: "Data link lost" in m.text, timeout=5)
        c.wait_mode(*HOLD, timeout=10)
        c.drain(0.5)
        assert c.mode() == HOLD


@pytest.mark.slow
def test_local_ned_position_setpoint():
    with running_mock(speed=5, param=[SLACK]) as mock, connect(mock) as c:
        hover_offboard(c)
        target = lambda: c.mav.set_position_target_local_ned_send(  # noqa: E731
            0, 1, 1, 1, 0x0DF8, 3.0, -2.0, -4.0, 0, 0, 0, 0, 0, 0, 0, 0)
        c.stream(4.0, 20, target)  # 20 s simulated
        p = c.wait("LOCAL_POSITION_NED", timeout=2)
        assert (p.x, p.y, p.z) == (pytest.approx(3.0, abs=0.05), pytest.approx(-2.0, abs=0.05),
                                   pytest.approx(-4.0, abs=0.05))
