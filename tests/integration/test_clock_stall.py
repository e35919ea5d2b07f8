"""End to end: a 0.5 s wall stall of the vehicle process mid-flight at --speed 10 is no failsafe.

`gcs run missions/hover.toml --headless --connect URL --speed 10` (a real subprocess) flies the
real sitl-mock started here; once tracking has begun the test SIGSTOPs the mock for 0.5 s of
wall time (5 s of vehicle time, were its clock to jump) and SIGCONTs it. The mock's world
freezes meanwhile, so the flight must complete (exit 0) with no failsafe on either side: no
failsafe in the mock's summary, no "Failsafe" STATUSTEXT and no mode other than the flight's
own (OFFBOARD, Hold, Land) in the vehicle's HEARTBEATs of the GCS's tlog.

This needs both halves of issue 10's item 6: the mock's bounded clock and the ground station's
vehicle-time staleness rule.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from sitl_mock.testing import running_mock  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
HOVER = ROOT / "missions" / "hover.toml"
SPEED = 10.0
STALL_WALL_S = 0.5

pytestmark = [pytest.mark.integration, pytest.mark.slow]

OFFBOARD, HOLD, LAND = 0x00060000, 0x03040000, 0x06040000


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (
        os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else ""
    )
    return env


def _control_rows(run_dir: Path) -> int:
    path = run_dir / "control.csv"
    if not path.exists():
        return 0
    return max(len(path.read_text().splitlines()) - 1, 0)


def _read_tlog(path: Path) -> list:
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while True:
        m = log.recv_match()
        if m is None:
            return out
        if m.get_type() != "BAD_DATA":
            out.append(m)


def test_mock_stall_mid_flight_completes_without_failsafe(tmp_path):
    out = tmp_path / "run"
    mock_log = tmp_path / "mock"
    stalled_at_row = None
    with running_mock(speed=SPEED, mission=str(HOVER), log=str(mock_log)) as mock:
        proc = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "run", str(HOVER), "--headless", "--connect",
             mock.api_url, "--speed", f"{SPEED:g}", "--out", str(out), "--quiet"],
            cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        try:
            deadline = time.monotonic() + 120
            while _control_rows(out) < 25:  # tracking has begun (~0.5 s of vehicle time)
                assert proc.poll() is None, proc.communicate()
                assert time.monotonic() < deadline, "tracking never started"
                time.sleep(0.01)
            stalled_at_row = _control_rows(out)
            os.kill(mock.pid, signal.SIGSTOP)
            try:
                time.sleep(STALL_WALL_S)
            finally:
                os.kill(mock.pid, signal.SIGCONT)
            stdout, stderr = proc.communicate(timeout=240)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert proc.returncode == 0, f"gcs run exited {proc.returncode}\n{stdout}\n{stderr}"
    summary = json.loads((mock_log / "summary.json").read_text())
    assert summary["failsafes"] == [], summary["failsafes"]
    assert summary["time_slips"] >= 1  # the stall did reach the mock's clock
    msgs = _read_tlog(out / "telemetry.tlog")
    vehicle = [m for m in msgs if m.get_srcSystem() == 1]
    texts = [str(m.text) for m in vehicle if m.get_type() == "STATUSTEXT"]
    assert not [t for t in texts if "Failsafe" in t or "offboard lost" in t.lower()], texts
    modes = [m.custom_mode for m in vehicle if m.get_type() == "HEARTBEAT" and m.type != 6]
    assert OFFBOARD in modes
    assert set(modes) <= {OFFBOARD, HOLD, LAND, 0x02040000}, sorted(set(modes))  # + TAKEOFF
    # the stall happened while tracking: a wall gap of the vehicle's LOCAL_POSITION_NED during
    # OFFBOARD, and tracking went on after it
    lpn_wall = [m._timestamp for m in vehicle if m.get_type() == "LOCAL_POSITION_NED"]
    gaps = [b - a for a, b in zip(lpn_wall, lpn_wall[1:], strict=False)]
    assert max(gaps) > 0.8 * STALL_WALL_S
    assert stalled_at_row is not None and _control_rows(out) > stalled_at_row + 25
