"""`gcs run` (a real subprocess) flying the bundled sitl-mock in its ArduCopter dialect
(``--mock-option autopilot=ardupilot``) over 127.0.0.1, sped up with --speed, checked from
what went over the wire (the GCS's telemetry.tlog, read with pymavlink's ardupilotmega
dialect) and what the mock says happened to its true plant (state.csv, summary.json), with
the same checks as the PX4 flights (tests/integration/test_gcs_flight.py).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from test_gcs_flight import (  # noqa: E402
    MISSIONS,
    ROOT,
    RUN_TIMEOUT_S,
    _env,
    _wait_rows,
    check_ended_landed_disarmed,
    check_run,
    gcs_cmd,
    read_csv,
    read_tlog,
    run_gcs,
)

from gcs.mission import load_mission  # noqa: E402
from sitl_mock.testing import running_mock  # noqa: E402

#: ArduPilot runs: faster than the PX4 ones (the suite's time), with a short PreArm window.
SPEED = float(os.environ.get("GCS_TEST_SPEED_ARDUPILOT", "4"))
ARDU = ("--mock-option", "autopilot=ardupilot", "--mock-option", "prearm_s=2")
GUIDED, BRAKE, LAND = 4, 17, 9

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def vehicle_modes(msgs: list) -> list[int]:
    """The vehicle's HEARTBEAT custom_mode sequence (Copter mode numbers), repeats removed."""
    out: list[int] = []
    for m in msgs:
        if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.type != 6:
            assert m.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
            if not out or out[-1] != m.custom_mode:
                out.append(m.custom_mode)
    return out


def check_ardupilot_wire(tlog: Path, mission) -> None:
    """ArduCopter's sequence as it went over the wire: GUID_TIMEOUT 1 s before arming (and
    the old 3 s back at the end), GUIDED, arm, NAV_TAKEOFF to the take-off altitude before any
    setpoint, tracking in GUIDED, BRAKE, LAND."""
    msgs = read_tlog(tlog)
    gcs = [m for m in msgs if m.get_srcSystem() == 255]
    sets = [m for m in gcs if m.get_type() == "PARAM_SET" and m.param_id == "GUID_TIMEOUT"]
    assert [round(m.param_value, 3) for m in sets] == [1.0, 3.0], sets
    confirmed = [
        m
        for m in msgs
        if m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == 1 and m.param_id == "GUID_TIMEOUT"
    ]
    assert any(abs(m.param_value - 1.0) < 1e-6 for m in confirmed)
    cmds = [m for m in gcs if m.get_type() == "COMMAND_LONG"]
    takeoff = [m for m in cmds if m.command == mavutil.mavlink.MAV_CMD_NAV_TAKEOFF]
    assert len(takeoff) == 1
    assert takeoff[0].param7 == pytest.approx(mission.vehicle.takeoff_altitude)
    arm = [
        m for m in cmds if m.command == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM and m.param1
    ]
    t_first_set, t_arm, t_takeoff = sets[0]._timestamp, arm[0]._timestamp, takeoff[0]._timestamp
    assert t_first_set < t_arm < t_takeoff
    sps = [m for m in gcs if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert sps and min(m._timestamp for m in sps) > t_takeoff
    assert sets[1]._timestamp > max(m._timestamp for m in sps)  # restored after the flight
    modes = vehicle_modes(msgs)
    assert modes[-5:] == [GUIDED, BRAKE, GUIDED, BRAKE, LAND], modes


@pytest.mark.cpu_paced
@pytest.mark.parametrize("mission_path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_bundled_mission_flies_on_ardupilot(mission_path, tmp_path):
    mission = load_mission(mission_path)
    out = tmp_path / "run"
    proc = run_gcs(
        str(mission_path), "--headless", "--lockstep", "--out", str(out), "--quiet", *ARDU
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = check_run(out, mission)  # u_max on the wire, landed+disarmed, true-plant errors
    assert summary["result"] == "completed" and summary["within_limits"] is True
    assert summary["autopilot"] == "ArduPilot"
    assert summary["autopilot_modes"] == {"external": "GUIDED", "hold": "BRAKE", "land": "LAND"}
    assert summary["autopilot_params"] == {"GUID_TIMEOUT": {"before": 3.0, "restored": True}}
    check_ardupilot_wire(out / "telemetry.tlog", mission)
    mock = json.loads((out / "mock" / "summary.json").read_text())
    assert mock["autopilot"] == "ardupilot" and mock["ardupilot"]["takeoffs"] == 1
    assert mock["ardupilot"]["guided_stops"] == {}  # no setpoint GUIDED could not serve
    assert mock["ardupilot"]["guid_timeout_s"] == pytest.approx(3.0)  # restored


@pytest.mark.cpu_paced
def test_same_record_on_both_autopilots(tmp_path):
    """The run directory of one mission has the same files and summary keys on either."""
    mission = ROOT / "missions" / "hover.toml"
    runs = {}
    for name, extra in (("px4", ()), ("ardupilot", ARDU)):
        out = tmp_path / name
        proc = run_gcs(
            str(mission), "--headless", "--lockstep", "--out", str(out), "--quiet", *extra
        )
        assert proc.returncode == 0, proc.stdout + proc.stderr
        runs[name] = out
    files = {k: sorted(p.name for p in v.iterdir()) for k, v in runs.items()}
    assert files["px4"] == files["ardupilot"]
    s = {k: json.loads((v / "summary.json").read_text()) for k, v in runs.items()}
    assert set(s["px4"]) == set(s["ardupilot"])
    assert s["px4"]["autopilot"] == "PX4" and s["px4"]["autopilot_params"] == {}
    assert s["px4"]["autopilot_modes"]["hold"] == "AUTO.LOITER"
    header = {k: (v / "control.csv").read_text().splitlines()[0] for k, v in runs.items()}
    assert header["px4"] == header["ardupilot"]


def _stop_gcs_mid_tracking(tmp_path: Path, sig: signal.Signals, speed: float):
    """Fly circle.toml on an ArduPilot mock from a `gcs run` subprocess; once it tracks,
    send ``sig`` to the GCS (SIGSTOP: for 1.5 s wall, then SIGCONT and let it finish;
    SIGKILL: wait 4 s of vehicle time). Returns (run dir, mock log dir, gcs exit code)."""
    mission = ROOT / "missions" / "circle.toml"
    out, log = tmp_path / "run", tmp_path / "mock"
    with running_mock(
        speed=speed, mission=str(mission), log=str(log), autopilot="ardupilot", prearm_s=2
    ) as mock:
        proc = subprocess.Popen(
            gcs_cmd(
                str(mission),
                "--headless",
                "--connect",
                mock.api_url,
                "--speed",
                str(speed),
                "--out",
                str(out),
                "--quiet",
            ),
            cwd=ROOT,
            env=_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            _wait_rows(out / "control.csv", 100, proc, RUN_TIMEOUT_S)
            if sig == signal.SIGSTOP:
                proc.send_signal(signal.SIGSTOP)
                time.sleep(1.5)
                proc.send_signal(signal.SIGCONT)
                proc.wait(timeout=RUN_TIMEOUT_S)
            else:
                proc.send_signal(signal.SIGKILL)
                proc.wait(timeout=10)
                time.sleep(4.0 / speed)
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.kill()
                proc.wait(timeout=10)
    return out, log, proc.returncode


def _stale_window(log: Path) -> tuple[float, float, float, list[dict[str, str]]]:
    """The mock's first GUIDED timeout during tracking: (its time, the last setpoint before
    it, the end of the stale window: the next setpoint or mode change, the state rows in
    between)."""
    mock = json.loads((log / "summary.json").read_text())
    timeouts = mock["ardupilot"]["guided_timeouts"]
    assert timeouts, f"GUIDED never timed out: {mock['ardupilot']}"
    t_to = float(timeouts[0])
    t_sp = sorted(float(r["t"]) for r in read_csv(log / "setpoints.csv"))
    t_last = max(t for t in t_sp if t < t_to)
    state = [r for r in read_csv(log / "state.csv") if float(r["t"]) > t_last]
    ends = [t for t in t_sp if t > t_last] + [float(r["t"]) for r in state if r["mode"] != "GUIDED"]
    t_end = min(ends) if ends else float(state[-1]["t"])
    return t_to, t_last, t_end, [r for r in state if float(r["t"]) < t_end]


def _speed(r: dict[str, str]) -> float:
    return float(np.linalg.norm([float(r["u"]), float(r["v"]), float(r["w"])]))


def test_stalled_gcs_leaves_ardupilot_on_a_stale_command_for_guid_timeout_only(tmp_path):
    """SIGSTOP the whole station for 1.5 s wall (3 s of vehicle time at speed 2, the length
    of ArduCopter's default GUID_TIMEOUT): the vehicle flies its last velocity for the 1 s
    the preflight set, then stops (the mock's GUIDED timeout fires ~1 s after the last
    setpoint); once the station runs again it commands BRAKE and lands."""
    speed = 2.0
    out, log, code = _stop_gcs_mid_tracking(tmp_path, signal.SIGSTOP, speed)
    t_to, t_last, t_end, rows = _stale_window(log)
    assert t_end - t_last > 2.0, "no stall in the setpoint stream"
    # GUID_TIMEOUT = 1 s took effect: the mock's timeout fired 1 s after the last setpoint
    assert t_to - t_last == pytest.approx(1.0, abs=0.15)
    # flying the stale command before the timeout (the circle's ~0.6 m/s), stopped after it
    before = [_speed(r) for r in rows if float(r["t"]) < t_last + 0.8]
    after = [_speed(r) for r in rows if float(r["t"]) > t_to + 1.0]
    assert before and min(before) > 0.3, before
    assert after and max(after) < 0.15, after
    # the station, running again, found itself stalled and commanded BRAKE, then landed. Who
    # sees the stall first is a race between two legitimate paths (the stream watchdog: event
    # "failsafe"; the control loop's lost-state rule: event "telemetry_lost"), so the wire is
    # the judge: a DO_SET_MODE to BRAKE from the station after the stall, and the vehicle in it
    msgs = read_tlog(out / "telemetry.tlog")
    events = [json.loads(ln) for ln in (out / "events.jsonl").read_text().splitlines()]
    said = [e for e in events if e["kind"] in ("failsafe", "telemetry_lost")]
    assert any("BRAKE" in e["message"] for e in said), events[-8:]
    brake_cmds = [
        m
        for m in msgs
        if m.get_srcSystem() == 255
        and m.get_type() == "COMMAND_LONG"
        and m.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE
        and round(m.param2) == BRAKE
    ]
    assert brake_cmds, "the station never commanded BRAKE"
    assert BRAKE in vehicle_modes(msgs)
    assert code == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["result"] == "aborted" and "GUIDED" in summary["reason"]
    check_ended_landed_disarmed([m for m in msgs if m.get_srcSystem() == 1])
    assert json.loads((log / "summary.json").read_text())["final"]["armed"] is False


def test_killed_gcs_leaves_ardupilot_hovering_in_guided(tmp_path):
    """SIGKILL the station mid-tracking: the last velocity is flown for GUID_TIMEOUT (1 s, as
    the preflight left it), then the vehicle hovers, still in GUIDED (ArduCopter changes no
    mode: no failsafe of its own for a lost setpoint stream)."""
    speed = 2.0
    _out, log, _code = _stop_gcs_mid_tracking(tmp_path, signal.SIGKILL, speed)
    t_to, t_last, t_end, rows = _stale_window(log)
    assert t_end - t_last > 2.0
    assert t_to - t_last == pytest.approx(1.0, abs=0.15)
    mock = json.loads((log / "summary.json").read_text())
    assert mock["ardupilot"]["guid_timeout_s"] == pytest.approx(1.0)  # nobody restored it
    assert {r["mode"] for r in rows} == {"GUIDED"}
    assert max(_speed(r) for r in rows if float(r["t"]) > t_to + 1.0) < 0.15
    assert mock["final"]["armed"] is True  # still flying: hovering where it stopped
