"""Lockstep between the station and sitl-mock (docs/lockstep.md), judged from the wire.

Determinism: the same mission, options and seed flown twice give the same control.csv, the
same summary (but wall-time fields) and tlogs whose payloads match message for message in each
direction; a different seed does not (the comparison is not blind). Faults: a lockstep station
against a wall-clock vehicle and the reverse are refused at connect (exit 2, nothing armed);
a grant to a wall-clock mock is ignored and said once; a station that stops granting freezes
the world and is reported once; a station that dies hands the vehicle to its own failsafe.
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

from gcs.testing import compare_flights  # noqa: E402
from mavcommon.px4 import MODE_OFFBOARD, px4_custom_mode  # noqa: E402
from sitl_mock.testing import running_mock  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions" / "paper_obstacle.toml"
HOVER = ROOT / "missions" / "hover.toml"
CIRCLE = ROOT / "missions" / "circle.toml"

pytestmark = [pytest.mark.integration]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH")
                                     else "")
    return env


def _gcs(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli", "run", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout, env=_env())


DISTURBED = {"gust": "0.3", "noise": "0.01", "wind": "0.4,-0.2,0", "latency_ms": "20"}


@pytest.mark.cpu_paced
def test_the_same_flight_twice(lockstep_flight):
    a = lockstep_flight(PAPER, seed=7, mock_options=DISTURBED, name="a")
    b = lockstep_flight(PAPER, seed=7, mock_options=DISTURBED, name="b")
    assert a.exit_code == 0, a.reason
    assert b.exit_code == 0, b.reason
    assert a.summary["lockstep_grants"] > 100
    assert compare_flights(a.run_dir, b.run_dir) == []
    c = lockstep_flight(PAPER, seed=8, mock_options=DISTURBED, name="c")
    assert c.exit_code == 0, c.reason
    diffs = compare_flights(a.run_dir, c.run_dir)
    assert any(d.startswith("control.csv") for d in diffs), diffs
    # the mock's own account: its world advanced only on grants, never on its wall clock
    assert a.mock_summary["lockstep"]["enabled"] is True
    assert a.mock_summary["time_slips"] == 0


def test_lockstep_against_a_wall_clock_vehicle_is_refused(tmp_path):
    with running_mock(mission=str(HOVER), log=str(tmp_path / "mock")) as mock:
        proc = _gcs(str(HOVER), "--headless", "--lockstep", "--connect", mock.api_url,
                    "--out", str(tmp_path / "run"), "--quiet")
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert lines[-1].startswith("error: --lockstep: the vehicle on"), proc.stderr
    assert "does not advertise lockstep" in lines[-1]
    summary = json.loads((tmp_path / "mock" / "summary.json").read_text())
    assert summary["arms"] == 0


def test_a_lockstep_vehicle_without_lockstep_is_refused(tmp_path):
    with running_mock(mission=str(HOVER), lockstep=True, log=str(tmp_path / "mock")) as mock:
        proc = _gcs(str(HOVER), "--headless", "--connect", mock.api_url,
                    "--out", str(tmp_path / "run"), "--quiet")
    assert proc.returncode == 2, proc.stderr
    assert "runs in lockstep" in proc.stderr and "--lockstep" in proc.stderr
    summary = json.loads((tmp_path / "mock" / "summary.json").read_text())
    assert summary["arms"] == 0 and summary["sim_time_s"] == 0.0


def _client(url: str):
    c = mavutil.mavlink_connection(url, source_system=255, source_component=190)
    return c


def _recv(c, kind: str, timeout: float, pred=lambda m: True):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = c.recv_match(type=kind, blocking=True, timeout=0.2)
        if m is not None and pred(m):
            return m
    return None


def test_a_tick_to_a_wall_clock_mock_is_ignored_and_said_once():
    with running_mock() as mock:
        c = _client(mock.api_url)
        assert _recv(c, "HEARTBEAT", 5.0) is not None
        for seq in range(1, 6):
            c.mav.named_value_int_send(seq, b"LOCKSTEP", seq * 20)
        texts = []
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            m = c.recv_match(type=["STATUSTEXT", "NAMED_VALUE_INT"], blocking=True, timeout=0.2)
            if m is None:
                continue
            assert m.get_type() == "STATUSTEXT", "a wall-clock mock never replies to a grant"
            texts.append(m.text)
        assert sum("Lockstep tick ignored" in t for t in texts) == 1, texts
        t1 = _recv(c, "LOCAL_POSITION_NED", 2.0).time_boot_ms
        time.sleep(0.5)
        t2 = _recv(c, "LOCAL_POSITION_NED", 2.0).time_boot_ms
        assert t2 > t1  # it keeps its wall clock


def _engage(c, upto_ms: int) -> int:
    """Heartbeat, then grants in 20 ms steps up to ``upto_ms``; returns the last reply time."""
    assert _recv(c, "NAMED_VALUE_INT", 5.0, lambda m: m.value == -1) is not None
    c.mav.heartbeat_send(6, 8, 0, 0, 4)
    t = 0
    for seq in range(1, upto_ms // 20 + 1):
        c.mav.named_value_int_send(seq, b"LOCKSTEP", seq * 20)
        rep = _recv(c, "NAMED_VALUE_INT", 5.0, lambda m, s=seq: m.value == s)
        assert rep is not None, f"no reply to grant {seq}"
        t = rep.time_boot_ms
    return t


def test_a_station_that_stops_granting_freezes_the_world_and_is_told_once():
    with running_mock(lockstep=True) as mock:
        c = _client(mock.api_url)
        t = _engage(c, 1000)
        assert t == 1000
        monitor = _client(mock.gcs_url)
        seen_times, texts = [], []
        end = time.monotonic() + 7.0  # past the mock's 5 s halt notice
        while time.monotonic() < end:
            m = monitor.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            if m.get_type() == "STATUSTEXT":
                texts.append(m.text)
            elif hasattr(m, "time_boot_ms"):
                seen_times.append(m.time_boot_ms)
        assert all(tb <= 1000 for tb in seen_times), max(seen_times)
        assert sum("no tick" in tx for tx in texts) == 1, texts
        # and it goes on from where it stood
        c.mav.named_value_int_send(10_000, b"LOCKSTEP", 1100)
        rep = _recv(c, "NAMED_VALUE_INT", 5.0, lambda m: m.value == 10_000)
        assert rep is not None and rep.time_boot_ms == 1100


def test_a_dead_station_hands_the_vehicle_to_its_failsafe(tmp_path):
    offboard = px4_custom_mode(*MODE_OFFBOARD)
    with running_mock(mission=str(CIRCLE), lockstep=True, log=str(tmp_path / "mock")) as mock:
        station = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "run", str(CIRCLE), "--headless", "--lockstep",
             "--connect", mock.api_url, "--out", str(tmp_path / "run"), "--quiet"],
            cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            monitor = _client(mock.gcs_url)
            hb = _recv(monitor, "HEARTBEAT", 90.0,
                       lambda m: m.get_srcSystem() == 1 and m.custom_mode == offboard
                       and m.base_mode & 128)
            assert hb is not None, "the station never flew the vehicle in OFFBOARD"
            # a little into tracking, then the station dies
            _recv(monitor, "LOCAL_POSITION_NED", 10.0)
            station.send_signal(signal.SIGKILL)
            station.wait(timeout=10)
            killed = time.monotonic()
            left = _recv(monitor, "HEARTBEAT", 15.0,
                         lambda m: m.get_srcSystem() == 1 and m.custom_mode != offboard)
            assert left is not None, "the vehicle stayed in OFFBOARD after the station died"
            took = time.monotonic() - killed
        finally:
            if station.poll() is None:
                station.kill()
                station.wait(timeout=10)
    summary = json.loads((tmp_path / "mock" / "summary.json").read_text())
    assert summary["lockstep"]["station_gone"] is True
    assert any("offboard" in str(f).lower() for f in summary["failsafes"]), summary["failsafes"]
    # probe every 1 s wall once halted for 1 s, then COM_OF_LOSS_T (1 s) on the wall clock
    assert took < 6.0, took


def _fly_against(mock, out: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "run", str(CIRCLE), "--headless", "--lockstep",
         "--connect", mock.api_url, "--out", str(out), "--quiet"],
        cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _tracking_rows(control: Path) -> int:
    try:
        return max(0, len(control.read_text().splitlines()) - 1)
    except OSError:
        return 0


def test_stalling_either_process_freezes_the_world_and_changes_nothing(tmp_path):
    """SIGSTOP the mock for 2 s, then the station past the mock's halt notice
    (HALT_NOTICE_WALL_S), mid-tracking: no failsafe fires (vehicle time does not pass while
    either is stopped) and the record is the unstalled flight's, field for field: the
    notice, a wall-timed frame no grant caused, is counted apart (summary link.
    wall_timed_frames) and is not part of the flight's tlog."""
    from sitl_mock.lockstep import HALT_NOTICE_WALL_S

    runs = {}
    for name in ("calm", "stalled"):
        out = tmp_path / name
        with running_mock(mission=str(CIRCLE), lockstep=True, seed=3,
                          log=str(tmp_path / f"{name}_mock")) as mock:
            station = _fly_against(mock, out)
            try:
                if name == "stalled":
                    end = time.monotonic() + 90.0
                    while _tracking_rows(out / "control.csv") < 20 and time.monotonic() < end:
                        assert station.poll() is None, station.stderr.read()
                        time.sleep(0.005)
                    for pid, stall_s in ((mock.pid, 2.0), (station.pid, HALT_NOTICE_WALL_S + 1.5)):
                        os.kill(pid, signal.SIGSTOP)
                        time.sleep(stall_s)
                        os.kill(pid, signal.SIGCONT)
                _, err = station.communicate(timeout=180)
            finally:
                if station.poll() is None:
                    station.kill()
                    station.wait(timeout=10)
            assert station.returncode == 0, err
        runs[name] = out
    assert _tracking_rows(runs["stalled"] / "control.csv") > 20
    assert compare_flights(runs["calm"], runs["stalled"]) == []
    link = json.loads((runs["stalled"] / "summary.json").read_text())["link"]
    assert link["wall_timed_frames"] >= 1, link  # the notice came, and was kept apart
    summary = json.loads((tmp_path / "stalled_mock" / "summary.json").read_text())
    assert summary["failsafes"] == []
    # the stopped station was never taken for gone; once it has exited after its disarm the
    # mock may see its port closed before the test stops the mock (that is not the stall)
    gone_t = summary["lockstep"]["station_gone_t_s"]
    end_t = json.loads((runs["stalled"] / "summary.json").read_text())["phase_timeline"][-1]
    assert end_t["phase"] == "end"
    assert gone_t is None or gone_t >= end_t["t_vehicle_s"], (gone_t, end_t)
