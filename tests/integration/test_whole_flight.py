"""Issue 12, the flight half: the whole flight (take-off to disarm) stays clear of every
obstacle, planned routes are flown, aborts never descend into an obstacle, a reference the
vehicle cannot follow is refused before arming, and a vehicle sending garbage neither crashes
the station nor gets armed.

Every clearance is verified from the vehicle's own LOCAL_POSITION_NED in the station's
telemetry.tlog between the vehicle's arming and disarming (``tlog_flight``), and where the
mock logged it, from the mock's true state; never from the station's summary.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from test_gcs_flight import (  # noqa: E402
    RUN_TIMEOUT_S,
    SPEED,
    _env,
    check_ended_landed_disarmed,
    check_wire,
    gcs_cmd,
    read_csv,
    run_gcs,
)
from tlog_flight import armed_flight, sphere_or_cylinder_clearance  # noqa: E402

from gcs.mission import load_mission  # noqa: E402
from mavcommon.held_ports import HeldUdpPort  # noqa: E402
from sitl_mock.testing import running_mock  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "gcs" / "data"
HELIX = DATA / "helix_over_sphere.toml"
TAKEOFF = DATA / "takeoff_under_obstacle.toml"
LOOK_AT = DATA / "look_at_on_path.toml"
HOSTILE = Path(__file__).resolve().parent / "hostile_vehicle.py"

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def clear_from_tlog(run_dir: Path, mission) -> list[float]:
    """Min clearance (m) per obstacle of every position the vehicle reported while armed;
    asserts it armed and disarmed, and that the flight has samples."""
    fl = armed_flight(run_dir / "telemetry.tlog")
    assert fl.armed_ever and fl.disarm_wall is not None, "never armed, or never disarmed"
    assert fl.p.shape[0] > 50, "too few positions while armed"
    return [float(np.min(sphere_or_cylinder_clearance(fl.p, ob))) for ob in mission.obstacles]


def true_clearance(run_dir: Path, mission) -> list[float]:
    """Min clearance (m) per obstacle of the mock's true plant over its whole log."""
    state = read_csv(run_dir / "mock" / "state.csv")
    pos = np.array([[float(r["x"]), float(r["y"]), float(r["z"])] for r in state])
    return [float(np.min(sphere_or_cylinder_clearance(pos, ob))) for ob in mission.obstacles]


def events(run_dir: Path) -> list[dict]:
    return [json.loads(ln) for ln in (run_dir / "events.jsonl").read_text().splitlines() if ln]


@pytest.mark.cpu_paced
def test_helix_over_a_sphere_lands_beside_it(tmp_path):
    mission = load_mission(HELIX)
    ball = mission.obstacles[0]
    out = tmp_path / "run"
    proc = run_gcs(str(HELIX), "--headless", "--lockstep", "--out", str(out), "--quiet")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    clear = clear_from_tlog(out, mission)
    assert clear[0] > 0.0, f"the vehicle entered the sphere: {clear[0]:.3f} m"
    assert min(true_clearance(out, mission)) > 0.0
    fl = armed_flight(out / "telemetry.tlog")
    c = np.asarray(ball.center)
    # the straight way down from where tracking ended would have gone through it ...
    ev = events(out)
    done = next(e for e in ev if e["kind"] == "tracking_done")
    i_end = int(np.searchsorted(fl.t, done["t_vehicle_s"]))
    assert np.hypot(*(fl.p[i_end, 0:2] - c[0:2])) < ball.radius
    # ... so it touched down beside the sphere, outside its footprint
    assert np.hypot(*(fl.p[-1, 0:2] - c[0:2])) > ball.radius
    assert fl.p[-1, 2] < 0.1
    assert any(e["kind"] == "landing_route" for e in ev)
    _, vehicle = check_wire(out / "telemetry.tlog", np.asarray(mission.vehicle.model.u_max))
    check_ended_landed_disarmed(vehicle)
    s = json.loads((out / "summary.json").read_text())
    assert s["within_limits"] is True
    assert set(s["min_clearance_by_phase_m"]) >= {"takeoff", "tracking", "hold", "landing"}
    assert [p["phase"] for p in s["phase_timeline"]][-1] == "end"


@pytest.mark.cpu_paced
def test_takeoff_under_an_obstacle_leaves_the_column_below_it(tmp_path):
    mission = load_mission(TAKEOFF)
    lamp = mission.obstacles[0]
    out = tmp_path / "run"
    proc = run_gcs(str(TAKEOFF), "--headless", "--lockstep", "--out", str(out), "--quiet")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    clear = clear_from_tlog(out, mission)
    assert clear[0] > 0.0, f"the vehicle entered the lamp: {clear[0]:.3f} m"
    assert min(true_clearance(out, mission)) > 0.0
    fl = armed_flight(out / "telemetry.tlog")
    # where the vehicle was above home (within the lamp's radius), it stayed below the lamp
    under = np.hypot(fl.p[:, 0], fl.p[:, 1]) < lamp.radius
    assert under.any()
    assert np.max(fl.p[under, 2]) < lamp.center[2] - lamp.radius
    # and it reached the hover point
    goal = np.asarray(mission.reference.sample(0.0).eta[0:3])
    assert np.min(np.linalg.norm(fl.p - goal, axis=1)) < 0.2
    s = json.loads((out / "summary.json").read_text())
    assert "transit" in s["min_clearance_by_phase_m"]


def _wait_above_sphere(control: Path, t_ref: float, proc: subprocess.Popen, timeout: float):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "gcs run ended early"
        if control.exists():
            rows = read_csv(control)
            if rows and rows[-1]["t_ref_s"] and float(rows[-1]["t_ref_s"]) >= t_ref:
                return
        time.sleep(0.05)
    raise AssertionError(f"tracking did not reach t = {t_ref} s in {timeout} s")


def test_abort_above_an_obstacle_does_not_descend_into_it(tmp_path):
    """SIGTERM while the helix passes over the sphere (t = 7.5 s): Hold, then a clear
    landing; the straight descent from there would have gone through the sphere."""
    mission = load_mission(HELIX)
    ball = mission.obstacles[0]
    out = tmp_path / "run"
    proc = subprocess.Popen(
        # wall clock: the operator's SIGTERM comes at a moment of the flight
        gcs_cmd(str(HELIX), "--headless", "--speed", str(SPEED), "--out", str(out), "--quiet"),
        cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        _wait_above_sphere(out / "control.csv", 7.4, proc, RUN_TIMEOUT_S)
        t_abort = time.time()
        proc.terminate()
        stdout, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 1, stdout + stderr
    fl = armed_flight(out / "telemetry.tlog")
    assert fl.disarm_wall is not None, "never disarmed after the abort"
    c = np.asarray(ball.center)
    i = int(np.searchsorted(fl.wall, t_abort))
    assert i < fl.p.shape[0]
    # at the abort the vehicle was over the sphere: straight down would have hit it
    assert np.hypot(*(fl.p[i, 0:2] - c[0:2])) < ball.radius
    after = sphere_or_cylinder_clearance(fl.p[i:], ball)
    assert np.min(after) > 0.0, f"the abort entered the sphere: {np.min(after):.3f} m"
    assert np.min(sphere_or_cylinder_clearance(fl.p, ball)) > 0.0
    assert min(true_clearance(out, mission)) > 0.0
    assert np.hypot(*(fl.p[-1, 0:2] - c[0:2])) > ball.radius and fl.p[-1, 2] < 0.1
    s = json.loads((out / "summary.json").read_text())
    assert s["result"] == "aborted"
    assert "abort" in s["min_clearance_by_phase_m"]


def test_look_at_on_path_refused_before_arming(tmp_path):
    out = tmp_path / "run"
    with running_mock(speed=SPEED, mission=str(LOOK_AT)) as mock:
        proc = run_gcs(
            str(LOOK_AT), "--headless", "--connect", mock.gcs_url, "--speed", str(SPEED),
            "--out", str(out), "--quiet", timeout=120,
        )
        assert proc.returncode == 2, proc.stdout + proc.stderr
        assert "mission refused: feasibility:" in proc.stderr
        assert "cannot be followed" in proc.stderr
        assert not out.exists(), "nothing may be started for a refused plan"
        # the engine's own preflight refuses it too, on a connected vehicle: never armed
        from gcs.engine import FlightSession, SessionError

        session = FlightSession(load_mission(LOOK_AT), mock.gcs_url, tmp_path / "engine",
                                time_scale=SPEED)
        try:
            session.connect()
            report = session.preflight()
            assert not report.ok
            plan = next(c for c in report.checks if c.name == "plan")
            assert not plan.ok and "feasibility" in plan.detail
            with pytest.raises(SessionError, match="preflight"):
                session.arm()
            time.sleep(1.0)
        finally:
            session.close()
    fl = armed_flight(tmp_path / "engine" / "telemetry.tlog")
    assert not fl.armed_ever and fl.station_arm_commands == 0


@pytest.fixture
def held_port():
    """A loopback UDP port held for the test (mavcommon.held_ports): the station the test
    starts binds beside the holder, and no other process is given it meanwhile."""
    with HeldUdpPort() as held:
        held.park()
        yield held.port


def _hostile(port: int, summary: Path, valid_every: int) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(HOSTILE), "--port", str(port), "--frames", "12000",
         "--duration", "120", "--valid-every", str(valid_every), "--summary", str(summary)],
        cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@pytest.mark.parametrize("valid_every", [0, 10], ids=["garbage_only", "some_valid_state"])
def test_gcs_run_against_a_hostile_vehicle(tmp_path, valid_every, held_port):
    port = held_port
    out = tmp_path / "run"
    hostile = _hostile(port, tmp_path / "hostile.json", valid_every)
    try:
        time.sleep(0.5)
        proc = run_gcs(
            "missions/hover.toml", "--headless", "--connect", f"udpin:127.0.0.1:{port}",
            "--out", str(out), timeout=120,
        )
    finally:
        _stop(hostile)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 1, text
    assert "Traceback" not in text
    s = json.loads((out / "summary.json").read_text())
    assert s["result"] == "failed"
    assert "preflight failed" in s["reason"]
    assert s["link"]["telemetry_invalid"] > 100
    # a flood went through the link (how much of it lands before the station quits on its
    # failed preflight is the machine's pace: 8,036 frames on a loaded run, >= 10^4 idle)
    assert s["link"]["messages_received"] >= 2_000, s["link"]
    assert s["link"]["receive_errors"] == 0
    if valid_every:
        assert "telemetry valid" in s["reason"]
    fl = armed_flight(out / "telemetry.tlog")
    assert not fl.armed_ever and fl.station_arm_commands == 0


def test_tui_session_against_a_hostile_vehicle(tmp_path, held_port):
    from gcs.tui.local import LocalSession
    from gcs.tui.protocol import CommandRefused
    from gcs.tui.view import view_from_snapshot

    port = held_port
    run_dir = tmp_path / "run"
    hostile = _hostile(port, tmp_path / "hostile.json", 7)
    session = LocalSession(
        load_mission(ROOT / "missions" / "hover.toml"), url=f"udpin:127.0.0.1:{port}",
        run_dir=run_dir,
    )
    view = None
    try:
        session.start()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # let >= 10^4 frames in
            # what the UI draws, from the engine's snapshot of the garbage state
            view = view_from_snapshot(session._session.snapshot(), session.mission, session.url)
            session.drain_events()
            st = session._session.link.telemetry()
            if (st.messages or 0) >= 10_000:
                break
            time.sleep(0.2)
        info = session.preflight()
        assert not info.ok and "telemetry" in info.headline
        with pytest.raises(CommandRefused, match="preflight"):
            session.arm()
        assert view is not None
    finally:
        session.close()
        _stop(hostile)
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["result"] == "failed" and s["link"]["telemetry_invalid"] > 100
    assert s["link"]["messages_received"] >= 10_000
    fl = armed_flight(run_dir / "telemetry.tlog")
    assert not fl.armed_ever and fl.station_arm_commands == 0


def test_vehicle_turning_hostile_in_flight(tmp_path, held_port):
    """Mid-tracking every LOCAL_POSITION_NED/ATTITUDE turns to NaN/inf/1e30 (a diverged
    estimator; heartbeats and health stay valid): the station refuses them, treats the state
    as lost like stale telemetry (no setpoint from it), aborts and lands; no crash, exit 1,
    summary.json with the link's counts, and the vehicle ends on the ground disarmed."""
    from hostile_vehicle import CorruptingProxy

    hover = ROOT / "missions" / "hover.toml"
    gcs_port = held_port
    out = tmp_path / "run"
    with running_mock(speed=SPEED, mission=str(hover), log=str(tmp_path / "mock")) as mock:
        proxy = CorruptingProxy(mock.gcs_port, mock.gcs_listen_port, gcs_port)
        proc = subprocess.Popen(
            gcs_cmd(str(hover), "--headless", "--connect", f"udpin:127.0.0.1:{gcs_port}",
                    "--speed", str(SPEED), "--out", str(out), "--quiet"),
            cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        try:
            _wait_above_sphere(out / "control.csv", 2.0, proc, RUN_TIMEOUT_S)
            proxy.corrupt()
            stdout, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
            n_corrupted = proxy.corrupted  # while the station was there
            # the station commanded AUTO.LAND; the vehicle disarms COM_DISARM_LAND (2 s) after
            # touching down, in its own time: give it that before it is stopped
            time.sleep(8.0 / SPEED + 1.0)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
            proxy.close()
    assert proc.returncode == 1, stdout + stderr
    assert "Traceback" not in stdout + stderr
    assert n_corrupted > 20
    s = json.loads((out / "summary.json").read_text())
    assert s["result"] == "aborted" and "telemetry lost" in s["reason"]
    assert s["link"]["telemetry_invalid"] >= min(100, n_corrupted // 2)
    assert s["link"]["receive_errors"] == 0
    # no setpoint was computed from garbage: none sent once the state stopped coming
    rows = read_csv(out / "control.csv")
    assert all(np.isfinite(float(r[k])) for r in rows for k in ("x", "y", "z", "psi"))
    mock_summary = json.loads((tmp_path / "mock" / "summary.json").read_text())
    # the station commanded AUTO.LAND; once disarmed PX4 is back in Hold (its recordings)
    modes = [r["mode"] for r in read_csv(tmp_path / "mock" / "state.csv")]
    assert "OFFBOARD" in modes and "AUTO.LAND" in modes[modes.index("OFFBOARD"):]
    assert mock_summary["final"]["mode"] == "AUTO.LOITER"
    assert mock_summary["final"]["armed"] is False
    assert mock_summary["final"]["state_enu_flu"][2] < 0.05
