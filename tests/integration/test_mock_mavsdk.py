"""sitl-mock flown by the real MAVSDK (PyPI ``mavsdk`` 4.x, asyncio API) over loopback UDP.

MAVSDK connects on the API link (like PX4's 14540), checks health, arms, takes off, flies
offboard with a body-frame velocity setpoint, stops offboard, lands and sees the auto-disarm.
A pymavlink listener on the GCS link records time-stamped LOCAL_POSITION_NED meanwhile, so the
motion can be compared with the closed-form first-order response (tau = 0.5 s, gain 1):
v(t) = c (1 - exp(-(t - t0)/tau)).
"""

from __future__ import annotations

import asyncio
import math
import threading

import mavsdk  # noqa: F401  (dev extra; a missing install fails loudly)
import pytest

from sitl_mock.testing import MavClient, running_mock

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SPEED = 4.0  # MAVSDK re-sends setpoints at 20 Hz wall = 5 Hz simulated
TAU = 0.5
CMD_FORWARD = 1.0  # m/s


class Recorder(threading.Thread):
    """Collects LOCAL_POSITION_NED and HEARTBEAT from the GCS link in a thread."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.client = MavClient(url)
        self.lpn: list = []
        self.modes: list[tuple[int, int]] = []  # (time_boot_ms of the latest LPN, custom_mode)
        self.stop_flag = threading.Event()

    def run(self) -> None:
        last_ms = 0
        while not self.stop_flag.is_set():
            m = self.client.pump(0.1)
            if m is None:
                continue
            if m.get_type() == "LOCAL_POSITION_NED":
                self.lpn.append(m)
                last_ms = m.time_boot_ms
            elif m.get_type() == "HEARTBEAT" and m.autopilot == 12:
                self.modes.append((last_ms, m.custom_mode))

    def close(self) -> None:
        self.stop_flag.set()
        self.join(5)
        self.client.close()


async def _wait_for(predicate, timeout: float, what: str, poll: float = 0.1):
    """Poll an async predicate until it returns a truthy value (or fail after timeout)."""
    deadline = asyncio.get_running_loop().time() + timeout
    while True:
        value = await predicate()
        if value:
            return value
        if asyncio.get_running_loop().time() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(poll)


async def _fly(mock, rec: Recorder) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    out: dict = {}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(mock.mavsdk_url)
        system = await sdk.first_autopilot(timeout_s=15)
        assert system is not None, "MAVSDK found no autopilot"
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        await _wait_for(tel.health_all_ok, 15, "health_all_ok")
        health = await tel.health()
        out["health"] = health
        await act.set_takeoff_altitude(2.5)
        await act.arm()
        await _wait_for(tel.armed, 5, "armed")
        await act.takeoff()
        await _wait_for(tel.in_air, 10, "in_air")

        async def hovering():
            pv = await tel.position_velocity_ned()
            mode = await tel.flight_mode()
            return mode == FlightMode.HOLD and abs(pv.position.down_m + 2.5) < 0.15

        await _wait_for(hovering, 15, "Hold at 2.5 m after take-off")
        out["yaw_deg_before"] = (await tel.heading()).heading_deg
        await off.set_velocity_body(VelocityBodyYawspeed(CMD_FORWARD, 0.0, 0.0, 0.0))
        await asyncio.sleep(0.6)  # let MAVSDK's 20 Hz re-sending build a stream (~3 s sim)
        async def in_offboard():
            return await tel.flight_mode() == FlightMode.OFFBOARD

        for _attempt in range(5):  # an ACK does not prove the switch (PX4): confirm, retry
            await off.start()
            try:
                await _wait_for(in_offboard, 1.0, "OFFBOARD")
                break
            except AssertionError:
                continue
        assert await in_offboard(), "OFFBOARD never confirmed"
        await asyncio.sleep(6.0 / SPEED)  # 6 s simulated of forward flight
        out["velocity_mavsdk"] = (await tel.position_velocity_ned()).velocity
        await off.stop()

        async def in_hold():
            return await tel.flight_mode() == FlightMode.HOLD

        await _wait_for(in_hold, 5, "Hold after offboard.stop()")
        await act.land()

        async def disarmed():
            return not await tel.armed()

        await _wait_for(disarmed, 20, "auto-disarm after landing")
        out["in_air_end"] = await tel.in_air()
    return out


def test_mavsdk_connect_health_takeoff_offboard_body_velocity_land():
    # COM_OF_LOSS_T 2.5 s simulated (0.6 s wall): a stall of MAVSDK's resend thread on a busy
    # machine is not an offboard loss
    with running_mock(speed=SPEED, param=["COM_OF_LOSS_T=2.5"]) as mock:
        rec = Recorder(mock.gcs_url)
        rec.client.wait_heartbeat(10)
        rec.client.set_interval(32, 50)  # LOCAL_POSITION_NED 50 Hz (simulated) on the GCS link
        rec.start()
        try:
            out = asyncio.run(asyncio.wait_for(_fly(mock, rec), 90))
        finally:
            rec.close()

    h = out["health"]
    assert h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok
    assert h.is_magnetometer_calibration_ok and h.is_local_position_ok
    assert h.is_global_position_ok and h.is_home_position_ok and h.is_armable
    assert out["in_air_end"] is False
    # start heading east (ENU yaw 0 = NED 90 deg): body forward is east (+y NED)
    assert out["yaw_deg_before"] == pytest.approx(90.0, abs=0.5)
    v = out["velocity_mavsdk"]
    assert v.east_m_s == pytest.approx(CMD_FORWARD, abs=0.03)
    assert abs(v.north_m_s) < 0.03 and abs(v.down_m_s) < 0.03

    # the offboard segment, from the time-stamped GCS-link recording
    offboard_ms = [t for t, mode in rec.modes if mode == 0x00060000]
    assert offboard_ms, "no OFFBOARD heartbeat recorded"
    t_on, t_off = offboard_ms[0] / 1000.0, offboard_ms[-1] / 1000.0
    seg = [m for m in rec.lpn if t_on - 1.0 <= m.time_boot_ms / 1000.0 <= t_off]
    half = next(m for m in seg if m.vy >= 0.5 * CMD_FORWARD)
    t0 = half.time_boot_ms / 1000.0 + TAU * math.log(1.0 - half.vy / CMD_FORWARD)
    # HEARTBEAT is 1 Hz (PX4 refuses another interval for it): OFFBOARD was entered between
    # the last heartbeat before it and the first one showing it
    before = [t / 1000.0 for t, mode in rec.modes if t < offboard_ms[0] and mode != 0x00060000]
    t_prev = before[-1] if before else t_on - 1.0
    assert t_prev - 0.3 < t0 < t_on + 0.3, "motion starts when OFFBOARD is entered"
    checked = 0
    for m in seg:
        t = m.time_boot_ms / 1000.0 - t0
        if 0.0 < t < 5.0:
            assert m.vy == pytest.approx(CMD_FORWARD * (1 - math.exp(-t / TAU)), abs=0.04)
            assert abs(m.vx) < 0.02
            checked += 1
    assert checked > 50
    # distance after 4 s: c (t - tau (1 - e^{-t/tau}))
    p_start = min(seg, key=lambda m: abs(m.time_boot_ms / 1000.0 - t0))
    p_4 = min(seg, key=lambda m: abs(m.time_boot_ms / 1000.0 - (t0 + 4.0)))
    t4 = (p_4.time_boot_ms - p_start.time_boot_ms) / 1000.0
    expect = CMD_FORWARD * (t4 - TAU * (1 - math.exp(-t4 / TAU)))
    assert p_4.y - p_start.y == pytest.approx(expect, abs=0.1)


async def _mavsdk_example(mock) -> dict:
    """MAVSDK's own offboard example: ONE ``set_velocity_body`` then ``offboard.start()`` at
    once, no retry (PX4 SITL flies it: its commander checks only the setpoint's age)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    out: dict = {}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(mock.mavsdk_url)
        system = await sdk.first_autopilot(timeout_s=15)
        assert system is not None, "MAVSDK found no autopilot"
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        await _wait_for(tel.health_all_ok, 15, "health_all_ok")
        await act.set_takeoff_altitude(2.0)
        await act.arm()
        await act.takeoff()

        async def hovering():
            pv = await tel.position_velocity_ned()
            mode = await tel.flight_mode()
            return mode == FlightMode.HOLD and abs(pv.position.down_m + 2.0) < 0.15

        await _wait_for(hovering, 15, "Hold at 2 m after take-off")
        await off.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        await off.start()

        async def in_offboard():
            return await tel.flight_mode() == FlightMode.OFFBOARD

        await _wait_for(in_offboard, 3.0, "OFFBOARD after one setpoint + offboard.start()")
        await asyncio.sleep(2.0 / SPEED)  # 2 s simulated of hovering on MAVSDK's re-sends
        out["mode_after"] = await tel.flight_mode()
        out["down_m"] = (await tel.position_velocity_ned()).position.down_m
        await off.stop()
        await act.land()

        async def disarmed():
            return not await tel.armed()

        await _wait_for(disarmed, 20, "auto-disarm after landing")
    return out


def test_mavsdk_example_one_setpoint_then_offboard_start():
    with running_mock(speed=SPEED, param=["COM_OF_LOSS_T=2.5"]) as mock:
        out = asyncio.run(asyncio.wait_for(_mavsdk_example(mock), 60))
    from mavsdk.asyncio.plugins.telemetry import FlightMode

    assert out["mode_after"] == FlightMode.OFFBOARD
    assert out["down_m"] == pytest.approx(-2.0, abs=0.15)  # zero velocity: it hovers
