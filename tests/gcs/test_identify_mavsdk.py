"""`gcs identify` on a tlog this station did not write: the real MAVSDK (PyPI ``mavsdk``) flies
the mock through the excitation of gcs.identify.excitation with ``set_velocity_body`` (BODY_NED,
mask 1479, re-sent by MAVSDK at 20 Hz), and the vehicle's own traffic log (the mock's
``traffic.tlog``) is identified. The mock's default plant is the first-order model of the
mission (tau 0.5/0.5/0.333/0.2 s, gain 1): the fit must find it."""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.identify.excitation import build_excitation
from sitl_mock.testing import running_mock

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
SPEED = 4.0


async def _wait_for(predicate, timeout: float, what: str) -> None:
    deadline = asyncio.get_running_loop().time() + timeout
    while not await predicate():
        if asyncio.get_running_loop().time() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(0.05)


async def _fly(url: str) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    exc = build_excitation(1.0, amplitude=0.5, pieces=("doublet", "steps"), hold_s=1.5)
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(url)
        system = await sdk.first_autopilot(timeout_s=15)
        assert system is not None
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        await _wait_for(tel.health_all_ok, 15, "health")
        await act.set_takeoff_altitude(3.0)
        await act.arm()
        await act.takeoff()

        async def hovering() -> bool:
            pv = await tel.position_velocity_ned()
            return (await tel.flight_mode() == FlightMode.HOLD
                    and abs(pv.position.down_m + 3.0) < 0.15)

        await _wait_for(hovering, 20, "Hold at 3 m")
        await off.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(0.3)

        async def in_offboard() -> bool:
            return await tel.flight_mode() == FlightMode.OFFBOARD

        for _ in range(5):
            await off.start()
            try:
                await _wait_for(in_offboard, 1.0, "OFFBOARD")
                break
            except AssertionError:
                continue
        assert await in_offboard()
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        while (t_sim := (loop.time() - t0) * SPEED) < exc.duration:
            u = exc(t_sim)  # FLU m/s + CCW rad/s -> MAVSDK's forward, right, down, CW deg/s
            await off.set_velocity_body(VelocityBodyYawspeed(
                float(u[0]), float(-u[1]), float(-u[2]), float(-math.degrees(u[3]))))
            await asyncio.sleep(0.02)
        await off.stop()
        await act.land()


def test_identify_a_mavsdk_flight_from_the_vehicles_own_tlog(tmp_path):
    log = tmp_path / "mock"
    with running_mock(speed=SPEED, log=str(log), param=["COM_OF_LOSS_T=2.5"]) as mock:
        asyncio.run(asyncio.wait_for(_fly(mock.mavsdk_url), 120))
    tlog = log / "traffic.tlog"
    assert tlog.is_file()
    out = tmp_path / "fit.json"
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "identify", str(tlog), "--delay",
                        "--json", str(out)], cwd=ROOT, capture_output=True, text=True,
                       timeout=200)
    assert r.returncode == 0, r.stdout + r.stderr
    fit = json.loads(out.read_text())
    truth = {"x": 0.5, "y": 0.5, "z": 1 / 3, "yaw": 0.2}
    assert set(fit["axes"]) == set(truth), fit["refused"]
    for ax, tau in truth.items():
        f = fit["axes"][ax]
        assert f["tau_s"] == pytest.approx(tau, rel=0.05), (ax, f)
        assert f["gain"] == pytest.approx(1.0, rel=0.05), (ax, f)
        assert 0.0 <= f["delay_s"] < 0.1 and f["r2"] > 0.95, (ax, f)
