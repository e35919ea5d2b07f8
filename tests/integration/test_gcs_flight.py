"""Loop-in-the-mock acceptance tests: `gcs run` (a real subprocess) against the real sitl-mock
process over 127.0.0.1 on free ports, sped up with --speed.

The checks read what went over the wire (the GCS's own telemetry.tlog, both directions, with
pymavlink) and what the mock says happened to its true plant (its --log state.csv and
summary.json), not the GCS's opinion of itself.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from controller.frames import body_ned_setpoint_to_command  # noqa: E402
from gcs.mission import load_mission  # noqa: E402
from sitl_mock.params import PARAM_DEFS  # noqa: E402
from sitl_mock.testing import running_mock  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = sorted((ROOT / "missions").glob("*.toml"))
PAPER = ROOT / "missions" / "paper_obstacle.toml"
#: Vehicle time / wall time for these runs. The loop's latency (state in -> setpoint out,
#: ~1.5 ms wall) fits easily at 10, but the whole machine can stall: a fresh-clone CI run saw
#: the mock starved of CPU for 0.39 s wall, which at speed 5 is ~2 s of vehicle time without
#: telemetry (the GCS rightly declared telemetry lost and the vehicle its offboard loss). At 2
#: such a stall stays under COM_OF_LOSS_T (1 s of vehicle time).
SPEED = float(os.environ.get("GCS_TEST_SPEED", "2"))
RUN_TIMEOUT_S = 240.0

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def gcs_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "gcs.cli", "run", *args]


def run_gcs(*args: str, timeout: float = RUN_TIMEOUT_S) -> subprocess.CompletedProcess:
    return subprocess.run(
        gcs_cmd(*args), cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=_env()
    )


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (
        os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else ""
    )
    return env


def read_tlog(path: Path) -> list:
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while True:
        m = log.recv_match()
        if m is None:
            return out
        if m.get_type() != "BAD_DATA":
            out.append(m)


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def param_default(name: str) -> float:
    return next(p.default for p in PARAM_DEFS if p.name == name)


def check_wire(tlog: Path, u_max: np.ndarray) -> tuple[list, list]:
    """Every outgoing setpoint is BODY_NED velocity+yaw-rate within u_max; returns
    (outgoing setpoints, vehicle messages)."""
    msgs = read_tlog(tlog)
    sps = [
        m
        for m in msgs
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.get_srcSystem() == 255
    ]
    assert sps, "no setpoints in the tlog"
    for m in sps:
        assert m.coordinate_frame == 8 and m.type_mask == 1479
        u = body_ned_setpoint_to_command(m.vx, m.vy, m.vz, m.yaw_rate)
        assert np.all(np.isfinite(u))
        # float32 on the wire: allow its rounding only
        assert np.all(np.abs(u) <= u_max * (1 + 1e-6)), f"setpoint {u} above u_max {u_max}"
    vehicle = [m for m in msgs if m.get_srcSystem() == 1]
    return sps, vehicle


def check_ended_landed_disarmed(vehicle_msgs: list) -> None:
    hbs = [m for m in vehicle_msgs if m.get_type() == "HEARTBEAT" and m.type != 6]
    ess = [m for m in vehicle_msgs if m.get_type() == "EXTENDED_SYS_STATE"]
    assert hbs and ess
    assert not hbs[-1].base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, "ended armed"
    assert ess[-1].landed_state == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND


def true_track_errors(run_dir: Path, mission) -> tuple[np.ndarray, list[float]]:
    """From the mock's true state: position error against the reference at the control
    steps' times, and each obstacle's minimum clearance over the whole flight."""
    rows = read_csv(run_dir / "control.csv")
    state = read_csv(run_dir / "mock" / "state.csv")
    ts = np.array([float(r["t"]) for r in state])
    pos = np.array([[float(r["x"]), float(r["y"]), float(r["z"])] for r in state])
    t_veh = np.array([float(r["t_vehicle_s"]) for r in rows])
    t_ref = np.array([float(r["t_ref_s"]) for r in rows])
    ref = mission.reference.sample_many(t_ref)
    p_true = np.stack([np.interp(t_veh, ts, pos[:, i]) for i in range(3)], axis=1)
    err = np.linalg.norm(p_true - ref.eta[:, 0:3], axis=1)
    clear = [float(np.min(o.clearance(pos))) for o in mission.obstacles]
    return err, clear


def check_run(run_dir: Path, mission) -> dict:
    summary = json.loads((run_dir / "summary.json").read_text())
    u_max = np.asarray(mission.vehicle.model.u_max)
    _, vehicle = check_wire(run_dir / "telemetry.tlog", u_max)
    check_ended_landed_disarmed(vehicle)
    rows = read_csv(run_dir / "control.csv")
    assert len(rows) >= 0.5 * mission.plan.track_duration_s / mission.controller.delta
    lim = mission.safety.max_tracking_error
    assert max(float(r["pos_err_m"]) for r in rows) <= lim
    for i, ob in enumerate(mission.obstacles):
        col = f"clearance_{ob.name}_m"
        assert min(float(r[col]) for r in rows) > 0.0, f"GCS saw {ob.name} penetrated"
        assert summary["min_clearance_m"][i] > 0.0
    # the whole flight, arming to disarm, from the vehicle's own LOCAL_POSITION_NED
    from tlog_flight import armed_flight, sphere_or_cylinder_clearance

    fl = armed_flight(run_dir / "telemetry.tlog")
    assert fl.armed_ever and fl.disarm_wall is not None and fl.p.shape[0] > 50
    for ob in mission.obstacles:
        c = float(np.min(sphere_or_cylinder_clearance(fl.p, ob)))
        assert c > 0.0, f"between arming and disarm the vehicle entered {ob.name} ({c:.3f} m)"
    err_true, clear_true = true_track_errors(run_dir, mission)
    assert np.max(err_true) <= lim
    assert all(c > 0.0 for c in clear_true), f"true plant hit an obstacle: {clear_true}"
    mock_summary = json.loads((run_dir / "mock" / "summary.json").read_text())
    assert mock_summary["umax"]["violations"] == 0
    assert mock_summary["final"]["armed"] is False
    return summary


@pytest.mark.cpu_paced
@pytest.mark.parametrize("mission_path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_bundled_mission_flies_to_completion(mission_path, tmp_path):
    mission = load_mission(mission_path)
    out = tmp_path / "run"
    proc = run_gcs(
        str(mission_path), "--headless", "--lockstep", "--out", str(out), "--quiet"
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == str(out)
    summary = check_run(out, mission)
    assert summary["result"] == "completed" and summary["within_limits"] is True
    assert summary["u_max_violations"] == 0
    assert all(
        a <= b * (1 + 1e-9) for a, b in zip(summary["max_abs_u"], summary["u_max"], strict=True)
    )
    assert (out / "mission.toml").read_text() == mission_path.read_text()


@pytest.mark.cpu_paced
def test_paper_mission_with_faults_completes_or_stops_safely(tmp_path):
    mission = load_mission(PAPER)
    out = tmp_path / "run"
    proc = run_gcs(
        str(PAPER),
        "--headless",
        "--lockstep",
        "--out",
        str(out),
        "--quiet",
        "--mock-option",
        "loss=0.2",
        "--mock-option",
        "latency_ms=50",
        "--mock-option",
        "wind=0.3,-0.2,0",
        "--mock-option",
        "mismatch=0.2",
        "--mock-option",
        "seed=7",
    )
    summary = json.loads((out / "summary.json").read_text())
    u_max = np.asarray(mission.vehicle.model.u_max)
    _, vehicle = check_wire(out / "telemetry.tlog", u_max)  # nothing above u_max, ever
    rows = read_csv(out / "control.csv")
    t_ref = [float(r["t_ref_s"]) for r in rows]
    mock_summary = json.loads((out / "mock" / "summary.json").read_text())
    assert mock_summary["umax"]["violations"] == 0
    # whichever way it ended, the vehicle is down and disarmed (its HEARTBEATs say so)
    check_ended_landed_disarmed(vehicle)
    assert mock_summary["final"]["armed"] is False
    if summary["result"] == "completed":
        # flown to the end: the reference was tracked for the planned time
        assert t_ref and t_ref[-1] >= mission.plan.track_duration_s - 2 * mission.controller.delta
        if proc.returncode == 0:
            assert summary["within_limits"] is True
            check_run(out, mission)
        else:  # flown, but a limit was broken: the summary names it
            assert summary["within_limits"] is False
            assert summary["reason"].startswith("mission flown, but outside its limits: ")
    else:
        # stopped safely: aborted (never "failed") for a named safety reason, after some
        # tracking, with the vehicle taken out of OFFBOARD into Hold and/or Land
        assert summary["result"] == "aborted" and proc.returncode == 1, summary["reason"]
        reason = summary["reason"]
        named = ("tracking error", "geofence", "altitude", "left OFFBOARD", "telemetry lost")
        assert any(n in reason for n in named), reason
        assert len(rows) >= 10 and 0.0 < t_ref[-1] < mission.plan.track_duration_s
        modes = _vehicle_heartbeat_modes(out / "telemetry.tlog")
        last_offboard = max(i for i, m in enumerate(modes) if m == "OFFBOARD")
        after = modes[last_offboard + 1 :]
        assert after and after[0] in ("AUTO.LOITER", "AUTO.LAND"), modes[-6:]
        assert "AUTO.LAND" in after, modes[-6:]


def _wait_rows(path: Path, n: int, proc: subprocess.Popen, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "gcs run ended early"
        if path.exists() and len(path.read_text().splitlines()) > n:
            return
        time.sleep(0.1)
    raise AssertionError(f"{path} did not get {n} rows in {timeout} s")


def test_killed_gcs_makes_the_vehicle_fail_safe(tmp_path):
    out = tmp_path / "run"
    log = tmp_path / "mock"
    speed = SPEED
    with running_mock(speed=speed, mission=str(PAPER), log=str(log)) as mock:
        proc = subprocess.Popen(
            gcs_cmd(
                str(PAPER),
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
            _wait_rows(out / "control.csv", 40, proc, RUN_TIMEOUT_S)
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
            time.sleep(4.0 / speed + 1.0)  # > COM_OF_LOSS_T of vehicle time, then some
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    # the mock's own log: offboard until the stream stopped, then its failsafe mode
    setpoints = read_csv(log / "setpoints.csv")
    state = read_csv(log / "state.csv")
    t_last_sp = max(float(r["t"]) for r in setpoints)
    after = [r for r in state if float(r["t"]) > t_last_sp]
    assert after, "mock log ends at the last setpoint"
    left = [float(r["t"]) for r in after if r["mode"] != "OFFBOARD"]
    assert left, "vehicle stayed in OFFBOARD after the GCS died"
    loss_t = param_default("COM_OF_LOSS_T")
    assert left[0] - t_last_sp <= loss_t + 0.5
    summary = json.loads((log / "summary.json").read_text())
    assert summary["failsafes"], "the mock reports no failsafe"
    # the run directory is readable up to the kill
    with open(out / "control.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    complete = [r for r in rows[1:] if len(r) == len(header)]
    assert len(complete) >= 40 and len(rows) - 1 - len(complete) <= 1
    for r in complete:
        float(r[header.index("t_vehicle_s")])
        float(r[header.index("x")])
    lines = (out / "events.jsonl").read_text().splitlines()
    for line in lines[:-1]:
        json.loads(line)
    assert any(json.loads(ln)["kind"] == "tracking" for ln in lines[:-1])
    assert read_tlog(out / "telemetry.tlog")


BROKEN = {
    "bad_toml": (lambda t: t + "\n[vehicle\n", "invalid TOML"),
    "unknown_key": (
        lambda t: t.replace("[vehicle]\n", "[vehicle]\ncolour = 3\n"),
        "vehicle.colour",
    ),
    "wrong_type": (lambda t: t.replace("horizon = 20", 'horizon = "twenty"'), "controller.horizon"),
    "wrong_shape": (
        lambda t: t.replace("geofence_min = [-6.0, -4.0, -0.5]", "geofence_min = [-6.0, -4.0]"),
        "safety.geofence_min",
    ),
    "negative_radius": (
        lambda t: t.replace("radius = 0.3 ", "radius = -0.3 "),
        "obstacles[0].radius",
    ),
    "u_max_zero": (
        lambda t: t.replace("u_max = [1.0, 1.0, 1.0, 1.0]", "u_max = [1.0, 1.0, 0.0, 1.0]"),
        "vehicle.u_max",
    ),
    "r_not_pd": (lambda t: t.replace("R = [1.0, 1.0, 1.0, 0.1]", "R = [1.0, 1.0, -1.0, 0.1]"),
                 "controller.R"),
    "deadline_over_delta": (
        lambda t: t.replace("deadline_ms = 25.0", "deadline_ms = 80.0"),
        "controller",
    ),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_mission_exits_2_naming_the_key(case, tmp_path):
    edit, key = BROKEN[case]
    text = PAPER.read_text()
    broken = edit(text)
    assert broken != text, "the edit did not apply: update the test to the mission file"
    path = tmp_path / f"{case}.toml"
    path.write_text(broken)
    out = tmp_path / "run"
    proc = run_gcs(str(path), "--headless", "--speed", "10", "--out", str(out), timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    err_lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(err_lines) == 1, proc.stderr
    assert str(path) in err_lines[0] and key in err_lines[0]
    assert not out.exists(), "a run directory was created for an invalid mission"


def test_broken_mission_arms_nothing_on_a_running_vehicle(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(PAPER.read_text().replace("radius = 0.3 ", "radius = -0.3 "))
    log = tmp_path / "mock"
    with running_mock(speed=10, log=str(log)) as mock:
        proc = run_gcs(str(path), "--headless", "--connect", mock.api_url, timeout=60)
        time.sleep(0.5)
    assert proc.returncode == 2
    summary = json.loads((log / "summary.json").read_text())
    assert summary["arms"] == 0 and summary["rx_messages"] == 0


@pytest.mark.cpu_paced
def test_signing_key_on_both_sides_flies(tmp_path):
    key = tmp_path / "key.txt"
    key.write_text("a shared passphrase\n")
    mission = load_mission(ROOT / "missions" / "hover.toml")
    out = tmp_path / "run"
    proc = run_gcs(
        str(mission.path),
        "--headless",
        "--lockstep",
        "--out",
        str(out),
        "--signing-key",
        str(key),
        "--quiet",
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    msgs = read_tlog(out / "telemetry.tlog")
    sps = [m for m in msgs if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert sps and all(m._header.incompat_flags & 1 for m in sps), "setpoints not signed"
    mock_summary = json.loads((out / "mock" / "summary.json").read_text())
    assert mock_summary["arms"] == 1 and mock_summary["final"]["armed"] is False


def test_signing_key_only_on_the_vehicle_gives_a_clear_error(tmp_path):
    key = tmp_path / "key.txt"
    key.write_text("only the vehicle knows\n")
    log = tmp_path / "mock"
    out = tmp_path / "run"
    with running_mock(speed=10, log=str(log), signing_key=str(key)) as mock:
        proc = run_gcs(
            str(PAPER),
            "--headless",
            "--connect",
            mock.api_url,
            "--speed",
            "10",
            "--out",
            str(out),
            timeout=120,
        )  # fails before arming: speed is moot
        time.sleep(0.5)
    assert proc.returncode == 1
    assert "vehicle rejects unsigned commands: check --signing-key" in proc.stderr
    summary = json.loads((log / "summary.json").read_text())
    assert summary["arms"] == 0
    assert json.loads((out / "summary.json").read_text())["result"] == "failed"


@pytest.mark.cpu_paced
def test_summary_keys(tmp_path):
    """The summary of a short flight has every documented key with the documented shapes."""
    mission = load_mission(ROOT / "missions" / "hover.toml")
    out = tmp_path / "run"
    proc = run_gcs(
        str(mission.path), "--headless", "--lockstep", "--out", str(out), "--quiet"
    )
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    for k in (
        "result",
        "reason",
        "rmse_m",
        "max_err_m",
        "yaw_rmse_rad",
        "min_clearance_m",
        "max_abs_u",
        "u_max",
        "u_max_violations",
        "fallbacks",
        "solve_ms_median",
        "solve_ms_p99",
        "duration_s",
    ):
        assert k in s, k
    assert len(s["max_abs_u"]) == 4 and len(s["u_max"]) == 4
    assert len(s["min_clearance_m"]) == len(mission.obstacles)
    assert math.isclose(s["duration_s"], mission.plan.track_duration_s, abs_tol=0.2)
    # and `gcs report` turns the real record into plots and a summary
    rep = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "report", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        env=_env(),
    )
    assert rep.returncode == 0, rep.stderr
    md = (out / "report.md").read_text()
    assert "**Result: completed**" in md and (out / "trajectory_xy.png").stat().st_size > 5000


def _wait_until(pred, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _vehicle_heartbeat_modes(tlog: Path) -> list[str]:
    """PX4 mode names of the vehicle's HEARTBEATs in a tlog, consecutive repeats removed."""
    from pymavlink import mavutil

    from gcs.link import px4_mode_name

    conn = mavutil.mavlink_connection(str(tlog))
    out: list[str] = []
    while (m := conn.recv_match(type="HEARTBEAT")) is not None:
        if m.get_srcSystem() == 1 and m.type != mavutil.mavlink.MAV_TYPE_GCS:
            name = px4_mode_name(m.custom_mode)
            if not out or out[-1] != name:
                out.append(name)
    return out


def test_flight_session_pause_resume_then_abort(tmp_path):
    """The operator API the TUI uses: pause holds (the stream stops, the mission clock stops),
    resume re-enters OFFBOARD and tracking goes on from where it paused, abort holds then
    lands; the mock's own log shows the same sequence."""
    import threading

    from gcs.engine import FlightSession

    mission = load_mission(ROOT / "missions" / "circle.toml")
    log = tmp_path / "mock"
    with running_mock(speed=SPEED, mission=str(mission.path), log=str(log)) as mock:
        s = FlightSession(mission, mock.api_url, tmp_path / "run", time_scale=SPEED)
        try:
            s.connect()
            assert s.preflight().ok
            s.arm()
            s.takeoff()
            assert s.snapshot().mode == "AUTO.LOITER"
            outcome: dict[str, str] = {}
            th = threading.Thread(target=lambda: outcome.setdefault("r", s.start_mission()))
            th.start()
            _wait_until(lambda: s.snapshot().elapsed_s > 3.0, 60, "tracking to t = 3 s")
            s.pause()
            _wait_until(lambda: s.snapshot().phase == "paused", 30, "paused")
            _wait_until(lambda: s.snapshot().mode == "AUTO.LOITER", 30, "Hold")
            t_paused = s.snapshot().elapsed_s
            time.sleep(2.0 / SPEED)  # 2 s of vehicle time in Hold
            assert s.snapshot().elapsed_s == pytest.approx(t_paused)  # the clock stopped
            s.resume()
            _wait_until(lambda: s.snapshot().elapsed_s > t_paused + 2.0, 60, "tracking again")
            assert s.snapshot().mode == "OFFBOARD"
            landing = s.abort()  # the abort job: Hold, then land; it runs next, at once
            th.join(timeout=120)
            assert outcome["r"] == "aborted"
            landing.result(timeout=120)
            snap = s.snapshot()
            assert snap.landed_state == "ON_GROUND" and not snap.armed
            assert snap.safety_counts.get("operator_abort") == 1
        finally:
            s.close()
    modes = [r["mode"] for r in read_csv(log / "state.csv")]
    seq = [m for i, m in enumerate(modes) if i == 0 or m != modes[i - 1]]
    if seq[-2:] == ["AUTO.LAND", "AUTO.LOITER"]:  # PX4 goes back to Hold once disarmed
        seq = seq[:-1]
    # take-off OFFBOARD, Hold, mission OFFBOARD, pause Hold, resume OFFBOARD, abort Hold, LAND.
    # The abort's Hold lasts only until the vehicle's next HEARTBEAT confirms it, which can be
    # shorter than the 50 Hz state log's period; then the vehicle's own HEARTBEATs (in the
    # GCS's tlog) must show it between the last OFFBOARD and LAND.
    if seq[-2] != "AUTO.LOITER":
        seq = [*seq[:-1], "AUTO.LOITER", seq[-1]]
        hb_modes = _vehicle_heartbeat_modes(tmp_path / "run" / "telemetry.tlog")
        last_offboard = max(i for i, m in enumerate(hb_modes) if m == "OFFBOARD")
        assert "AUTO.LOITER" in hb_modes[last_offboard:], hb_modes[-8:]
    assert seq[-6:] == [
        "AUTO.LOITER",
        "OFFBOARD",
        "AUTO.LOITER",
        "OFFBOARD",
        "AUTO.LOITER",
        "AUTO.LAND",
    ]
    rows = read_csv(tmp_path / "run" / "control.csv")
    t_ref = [float(r["t_ref_s"]) for r in rows]
    assert all(b > a for a, b in zip(t_ref, t_ref[1:], strict=False))  # no jump back, no gap
    assert max(b - a for a, b in zip(t_ref, t_ref[1:], strict=False)) < 1.0


def test_stalled_vehicle_link_stops_the_stream_no_stale_resend(tmp_path):
    """Freeze the mock (SIGSTOP) mid-tracking for longer than the dead-link wall bound
    (``max(telemetry_timeout_s, 1 s)``, unscaled): while no telemetry arrives the GCS sends no
    setpoint (nothing is re-sent from old data), declares the telemetry lost, and the run
    ends aborted with the vehicle landed."""
    import threading

    from gcs.engine import run_mission
    from gcs.safety import link_dead_wall_s

    mission = load_mission(PAPER)
    out = tmp_path / "run"
    result: dict[str, object] = {}
    with running_mock(speed=SPEED, mission=str(PAPER), log=str(tmp_path / "mock")) as mock:
        th = threading.Thread(
            target=lambda: result.setdefault(
                "r", run_mission(mission, mock.api_url, out, time_scale=SPEED)
            )
        )
        th.start()
        try:
            _wait_until(
                lambda: (
                    (out / "control.csv").exists()
                    and len((out / "control.csv").read_text().splitlines()) > 30
                ),
                120,
                "tracking",
            )
            os.kill(mock.pid, signal.SIGSTOP)
            time.sleep(link_dead_wall_s(mission.safety.telemetry_timeout_s) + 1.5)
        finally:
            os.kill(mock.pid, signal.SIGCONT)
        th.join(timeout=180)
    res = result["r"]
    assert res.result == "aborted" and "telemetry lost" in res.reason  # type: ignore[attr-defined]
    msgs = read_tlog(out / "telemetry.tlog")
    lpn_wall = [m._timestamp for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    gaps = np.diff(lpn_wall)
    i = int(np.argmax(gaps))
    gap_start, gap_end = lpn_wall[i], lpn_wall[i + 1]
    assert gap_end - gap_start > 0.8  # the freeze
    limit = mission.safety.telemetry_timeout_s / SPEED
    late = [
        m._timestamp
        for m in msgs
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
        and gap_start + 2 * limit < m._timestamp < gap_end
    ]
    assert not late, f"{len(late)} setpoints sent without fresh telemetry"
    events = [json.loads(ln) for ln in (out / "events.jsonl").read_text().splitlines()]
    assert any(e["kind"] == "telemetry_lost" and "failsafe" in e["message"] for e in events)
    check_ended_landed_disarmed([m for m in msgs if m.get_srcSystem() == 1])


def test_wrong_signing_key_gives_a_clear_error(tmp_path):
    (tmp_path / "vehicle.txt").write_text("the vehicle's passphrase\n")
    (tmp_path / "gcs.txt").write_text("a different passphrase\n")
    log = tmp_path / "mock"
    with running_mock(speed=10, log=str(log), signing_key=str(tmp_path / "vehicle.txt")) as mock:
        proc = run_gcs(
            str(PAPER),
            "--headless",
            "--connect",
            mock.api_url,
            "--out",
            str(tmp_path / "run"),
            "--signing-key",
            str(tmp_path / "gcs.txt"),
            timeout=120,
        )
        time.sleep(0.5)
    assert proc.returncode == 1
    assert "check --signing-key" in proc.stderr
    assert json.loads((log / "summary.json").read_text())["arms"] == 0
