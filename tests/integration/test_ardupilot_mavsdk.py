"""MAVSDK (PyPI ``mavsdk`` 4.x) flies ``sitl-mock --autopilot ardupilot`` over loopback UDP.

MAVSDK detects an ArduCopter from the HEARTBEAT and uses its ArduPilot code paths: arming is
refused (FAILED, PreArm) until the mock's EKF has GPS, then ``arm``; ``takeoff`` (GUIDED +
NAV_TAKEOFF to the take-off altitude); ``offboard`` velocity in the body frame (GUIDED
setpoints); ``offboard.stop`` (a hold mode); ``land`` (LAND, auto-disarm). ``health_all_ok``
is not waited for: it never becomes true on ArduPilot. Motion is checked in the mock's
state.csv against the first-order response (tau 0.5 s, gain 1) of the velocity loop.
"""

from __future__ import annotations

import asyncio
import csv
import json
import math
import threading
from pathlib import Path

import mavsdk  # noqa: F401  (dev extra; a missing install fails loudly)
import pytest

from mavcommon import ardupilot as ap
from sitl_mock.testing import MavClient, running_mock

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SPEED = 4.0
PREARM_S = 40.0  # 10 s wall: MAVSDK is connected and has tried to arm before
ARDUPILOT = 3
FORWARD = 0.8  # m/s (below the default u_max of 1 m/s)
TAU = 0.5


class ModeRecorder(threading.Thread):
    """Collects (custom_mode, armed) from the ArduCopter HEARTBEATs on the GCS link."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.client = MavClient(url)
        self.modes: list[tuple[int, bool]] = []
        self.stop_flag = threading.Event()

    def run(self) -> None:
        while not self.stop_flag.is_set():
            m = self.client.pump(0.1)
            if m is not None and m.get_type() == "HEARTBEAT" and m.autopilot == ARDUPILOT:
                item = (int(m.custom_mode), bool(m.base_mode & 0x80))
                if not self.modes or self.modes[-1] != item:
                    self.modes.append(item)

    def close(self) -> None:
        self.stop_flag.set()
        self.join(5)
        self.client.close()


async def _wait_for(predicate, timeout: float, what: str, poll: float = 0.1):  # noqa: ANN001, ANN202
    deadline = asyncio.get_running_loop().time() + timeout
    while True:
        value = await predicate()
        if value:
            return value
        if asyncio.get_running_loop().time() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(poll)


async def _fly(mock) -> dict:  # noqa: ANN001
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    out: dict = {"arm_refusals": 0}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(mock.mavsdk_url)
        system = await sdk.first_autopilot(timeout_s=15)
        assert system is not None, "MAVSDK found no autopilot"
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        deadline = asyncio.get_running_loop().time() + 30
        while True:  # arm, retrying while PreArm refuses (bounded)
            try:
                await act.arm()
                break
            except ActionError:
                out["arm_refusals"] += 1
                assert asyncio.get_running_loop().time() < deadline, "never armable"
                await asyncio.sleep(0.5)
        await _wait_for(tel.armed, 5, "armed")
        await act.set_takeoff_altitude(2.0)
        await act.takeoff()

        async def at_altitude():
            pv = await tel.position_velocity_ned()
            return abs(pv.position.down_m + 2.0) < 0.1

        await _wait_for(at_altitude, 15, "2 m after take-off")
        await off.set_velocity_body(VelocityBodyYawspeed(FORWARD, 0.0, 0.0, 0.0))
        await off.start()
        await asyncio.sleep(5.0 / SPEED)  # ~5 s simulated of forward flight
        await off.stop()

        async def holding():
            return await tel.flight_mode() == FlightMode.HOLD

        await _wait_for(holding, 5, "a hold mode after offboard.stop()")
        await act.land()

        async def disarmed():
            return not await tel.armed()

        await _wait_for(disarmed, 30, "auto-disarm after LAND")
    return out


def test_mavsdk_flies_the_ardupilot_mock(tmp_path: Path) -> None:
    log = tmp_path / "mock"
    with running_mock(speed=SPEED, autopilot="ardupilot", prearm_s=PREARM_S,
                      log=str(log)) as mock:
        rec = ModeRecorder(mock.gcs_url)
        rec.start()
        try:
            out = asyncio.run(asyncio.wait_for(_fly(mock), 120))
        finally:
            rec.close()
    assert out["arm_refusals"] >= 1  # PreArm refused the first attempt(s)

    armed_modes = [ap.copter_mode_name(m) for m, armed in rec.modes if armed]
    assert "GUIDED" in armed_modes and armed_modes[-1] == "LAND", rec.modes
    hold = armed_modes[armed_modes.index("GUIDED") + 1]
    assert hold in ("BRAKE", "LOITER"), armed_modes  # MAVSDK's HOLD on ArduCopter

    summary = json.loads((log / "summary.json").read_text())
    assert summary["ardupilot"]["takeoffs"] == 1
    assert summary["ardupilot"]["guided_stops"] == {}
    assert summary["ardupilot"]["disarms"][-1]["why"] == "landed"
    assert summary["umax"]["violations"] == 0

    with open(log / "setpoints.csv", newline="") as f:
        sps = list(csv.DictReader(f))
    assert sps and all(int(r["frame"]) in (ap.FRAME_BODY_NED, ap.FRAME_LOCAL_NED) for r in sps)
    assert all(r["mode"] == "GUIDED" for r in sps)
    with open(log / "state.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    first = next(r for r in sps if float(r["vx"]) > 0 or float(r["u_fwd"]) > 0)
    t0 = float(first["t"])
    # forward speed follows v(t) = c (1 - exp(-(t - t0)/tau)) after the first setpoint
    for r in rows:
        t = float(r["t"])
        if t0 + 0.5 <= t <= t0 + 1.0 and r["mode"] == "GUIDED":
            want = FORWARD * (1 - math.exp(-(t - t0) / TAU))
            assert float(r["u"]) == pytest.approx(want, abs=0.05), (t - t0, r["u"])
    peak = max(float(r["u"]) for r in rows if r["mode"] == "GUIDED")
    assert peak == pytest.approx(FORWARD, abs=0.02)
    assert float(rows[-1]["z"]) == pytest.approx(0.0, abs=0.03) and rows[-1]["armed"] == "0"
