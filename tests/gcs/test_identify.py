"""`gcs identify`: the fit against data from known first-order models (exact simulation, with
and without delay and noise), refusal of unexcited axes, --write keeping comments, the CLI, and
the whole chain on tlogs of real flights of the bundled mock."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from gcs.cli import app
from gcs.identify.data import FlightData, InputSignal, Segment
from gcs.identify.fit import AxisFit, AxisRefused, fit_axis, fit_flights
from gcs.identify.write import WriteError, update_mission_text
from gcs.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
TAU = np.array([0.7, 0.45, 0.3, 0.25])
GAIN = np.array([0.9, 1.1, 0.95, 1.0])


def random_steps(rng: np.random.Generator, duration: float, sp_dt: float = 0.05,
                 amp: np.ndarray | None = None) -> InputSignal:
    """Setpoints every sp_dt, each axis a random level held 0.5-2 s (|u| <= amp)."""
    amp = np.ones(4) if amp is None else amp
    ts = np.arange(0.0, duration, sp_dt)
    u = np.zeros((len(ts), 4))
    cur = np.zeros(4)
    nxt = np.zeros(4)
    for k, t in enumerate(ts):
        for i in range(4):
            if t >= nxt[i]:
                cur[i] = rng.uniform(-1, 1) * amp[i]
                nxt[i] = t + rng.uniform(0.5, 2.0)
        u[k] = cur
    return InputSignal(ts, u)


def first_order_data(inp: InputSignal, duration: float, delay: float = 0.0,
                     noise: float = 0.0, seed: int = 0, dt: float = 0.02) -> FlightData:
    """tau v' = -v + gain u(t - delay) integrated exactly (the input is piecewise constant:
    step h = 1 ms lands on every setpoint edge), sampled every dt, optional white noise."""
    h = 0.001
    n_fine = int(round(duration / h))
    v = np.zeros(4)
    every = int(round(dt / h))
    out = []
    a = np.exp(-h / TAU)
    t_fine = np.arange(n_fine) * h
    ud = np.nan_to_num(inp.mean(t_fine - delay, t_fine - delay + h))
    for k in range(n_fine):
        if k % every == 0:
            out.append(v.copy())
        v = a * v + (1 - a) * GAIN * ud[k]
    V = np.array(out)
    V = V + np.random.default_rng(seed).normal(0.0, noise, V.shape) if noise else V
    t = np.arange(len(V)) * dt
    return FlightData("synthetic", [Segment(t, V, inp)], len(inp.t), dt)


@pytest.fixture(scope="module")
def synthetic() -> dict[str, FlightData]:
    rng = np.random.default_rng(7)
    inp = random_steps(rng, 61.0)
    return {
        "plain": first_order_data(inp, 60.0),
        "delayed": first_order_data(inp, 60.0, delay=0.13),
        "noisy": first_order_data(inp, 60.0, delay=0.08, noise=0.02, seed=3),
    }


def test_fit_recovers_tau_and_gain_within_1_percent(synthetic):
    res = fit_flights([synthetic["plain"]], ["x", "y", "z", "yaw"])
    for i, ax in enumerate(("x", "y", "z", "yaw")):
        r = res[ax]
        assert isinstance(r, AxisFit), r
        assert r.tau_s == pytest.approx(TAU[i], rel=0.01)
        assert r.gain == pytest.approx(GAIN[i], rel=0.01)
        assert r.delay_s == 0.0
        assert r.r2 > 0.999 and r.nrmse < 0.01


def test_fit_with_delay_recovers_it(synthetic):
    res = fit_flights([synthetic["delayed"]], ["x", "y", "z", "yaw"], fit_delay=True)
    for i, ax in enumerate(("x", "y", "z", "yaw")):
        r = res[ax]
        assert isinstance(r, AxisFit), r
        assert r.delay_s == pytest.approx(0.13, abs=0.005)
        assert r.tau_s == pytest.approx(TAU[i], rel=0.01)
        assert r.gain == pytest.approx(GAIN[i], rel=0.01)
    # without --delay the same data fits worse on held-out data and the lag absorbs the delay
    r0 = fit_axis([synthetic["delayed"]], "x", fit_delay=False)
    assert isinstance(r0, AxisFit)
    assert r0.tau_s > TAU[0] + 0.05 and r0.r2 < res["x"].r2


def test_fit_is_unbiased_under_measurement_noise(synthetic):
    """Output-error refinement: 0.02 m/s white noise on every sample, still within 3 %."""
    res = fit_flights([synthetic["noisy"]], ["x", "yaw"], fit_delay=True)
    for ax, i in (("x", 0), ("yaw", 3)):
        r = res[ax]
        assert isinstance(r, AxisFit), r
        assert r.tau_s == pytest.approx(TAU[i], rel=0.03)
        assert r.gain == pytest.approx(GAIN[i], rel=0.03)
        assert r.delay_s == pytest.approx(0.08, abs=0.01)


def test_unexcited_axis_and_too_little_data_are_refused():
    rng = np.random.default_rng(1)
    inp = random_steps(rng, 31.0, amp=np.array([1.0, 0.01, 0.0, 1.0]))
    fd = first_order_data(inp, 30.0)
    res = fit_flights([fd], ["x", "y", "z", "yaw"])
    assert isinstance(res["x"], AxisFit) and isinstance(res["yaw"], AxisFit)
    for ax in ("y", "z"):
        assert isinstance(res[ax], AxisRefused)
        assert f"does not excite {ax}" in res[ax].reason
    short = first_order_data(random_steps(rng, 4.0), 3.0)
    r = fit_axis([short], "x")
    assert isinstance(r, AxisRefused) and "too few usable samples" in r.reason


def test_input_signal_means_are_exact():
    inp = InputSignal(np.array([0.0, 1.0, 2.0]),
                      np.array([[1, 0, 0, 0], [3, 0, 0, 0], [np.nan] * 4], float))
    m = inp.mean(np.array([0.5, -0.5, 1.5]), np.array([1.5, 0.5, 2.5]))
    assert m[0, 0] == pytest.approx(2.0)  # half at 1, half at 3
    assert np.isnan(m[1, 0]) and np.isnan(m[2, 0])  # before the first / unknown setpoint


MISSION = """\
# my vehicle: tuned by hand
name = "mine"

[vehicle]
# time constants fwd, left, up, yaw
tau = [0.5, 0.5, 0.333, 0.2]   # s
u_max = 1.0  # m/s
takeoff_altitude = 1.5

[trajectory]  # a hover
type = "hover"
position = [0.0, 0.0, 1.5]

[plan]
duration = 5.0
"""


def test_horizon_error_is_the_model_s_position_drift_over_the_window():
    """A command u0 held from the steady state v = g u0; a model with gain g' and the true tau
    drifts by (g' - g) u0 (T - tau (1 - exp(-T / tau))) over a window T (exactly, every
    window alike); the true model drifts by nothing; hover windows are not counted."""
    from gcs.identify.fit import _Piece, horizon_error

    tau, g, g_model, u0, dt = 0.4, 0.9, 0.6, 0.8, 0.02
    t = np.arange(0.0, 20.0 + dt / 2, dt)
    inp = InputSignal(np.array([-1.0, 30.0]), np.array([[u0, 0, 0, 0], [u0, 0, 0, 0]]))
    steady = _Piece(t, np.full(len(t), g * u0), inp)
    for horizon in (0.5, 1.0, 2.0):
        want = (g - g_model) * u0 * (horizon - tau * (1 - math.exp(-horizon / tau)))
        err, n = horizon_error([steady], 0, tau, g_model, 0.0, dt, horizon)
        assert err == pytest.approx(want, rel=2e-3) and n > 50
        assert horizon_error([steady], 0, tau, g, 0.0, dt, horizon)[0] == pytest.approx(0, abs=1e-9)
    hover = InputSignal(np.array([-1.0, 30.0]), np.zeros((2, 4)))
    err, n = horizon_error([_Piece(t, np.zeros(len(t)), hover)], 0, tau, g, 0.0, dt, 1.0)
    assert n == 0 and math.isnan(err)


def test_fit_reports_the_horizon_error_of_the_model_it_fitted(synthetic):
    exact = fit_axis([synthetic["plain"]], "x", horizon_s=1.0)
    assert isinstance(exact, AxisFit) and exact.horizon_windows > 100
    assert exact.horizon_error < 2e-3  # the data is the model: nothing to drift
    noisy = fit_axis([synthetic["noisy"]], "x", fit_delay=True, horizon_s=1.0)
    longer = fit_axis([synthetic["noisy"]], "x", fit_delay=True, horizon_s=2.0)
    assert isinstance(noisy, AxisFit) and isinstance(longer, AxisFit)
    assert exact.horizon_error < noisy.horizon_error < longer.horizon_error
    assert noisy.as_json()["horizon_s"] == 1.0


def _fit(ax: str, tau: float, gain: float, delay: float = 0.0,
         horizon_error: float = math.nan) -> AxisFit:
    return AxisFit(ax, tau, gain, delay, 0.01, 0.99, 100, 50, horizon_error=horizon_error)


def test_write_puts_the_largest_translational_horizon_error_into_obstacle_margin(tmp_path):
    fits = {"x": _fit("x", 0.3, 0.9, horizon_error=0.1081),
            "z": _fit("z", 0.3, 0.9, horizon_error=0.02),
            "yaw": _fit("yaw", 0.1, 1.0, horizon_error=0.5)}  # rad: not a distance
    data = tomllib.loads(update_mission_text(MISSION, fits, tmp_path / "m.toml", False))
    assert data["controller"] == {"obstacle_margin": 0.11}  # rounded up to the centimetre
    # an existing [controller] keeps its other keys; no horizon error measured: left alone
    with_ctl = MISSION + "\n[controller]\nhorizon = 30\nobstacle_margin = 0.05\n"
    data = tomllib.loads(update_mission_text(with_ctl, fits, tmp_path / "m.toml", False))
    assert data["controller"] == {"horizon": 30, "obstacle_margin": 0.11}
    data = tomllib.loads(update_mission_text(with_ctl, {"x": _fit("x", 0.3, 0.9)},
                                             tmp_path / "m.toml", False))
    assert data["controller"]["obstacle_margin"] == 0.05
    p = tmp_path / "m.toml"
    p.write_text(update_mission_text(MISSION, fits, p, False))
    assert load_mission(p).controller.obstacle_margin == 0.11


def test_write_updates_only_model_keys_and_keeps_comments(tmp_path):
    fits = {"x": _fit("x", 0.612345, 0.87, 0.11), "yaw": _fit("yaw", 0.25, 0.98, 0.07)}
    new = update_mission_text(MISSION, fits, tmp_path / "m.toml", write_delay=True)
    for line in ("# my vehicle: tuned by hand", "# time constants fwd, left, up, yaw",
                 "u_max = 1.0  # m/s", "[trajectory]  # a hover", "# s"):
        assert line in new
    data = tomllib.loads(new)
    assert data["vehicle"]["tau"] == [0.6123, 0.5, 0.333, 0.25]
    assert data["vehicle"]["gain"] == [0.87, 1.0, 1.0, 0.98]
    assert data["vehicle"]["delay"] == pytest.approx(0.09)  # median of 0.11 and 0.07
    assert data["trajectory"] == tomllib.loads(MISSION)["trajectory"]
    # only the [vehicle] lines differ
    old_lines, new_lines = MISSION.splitlines(), new.splitlines()
    changed = [ln for ln in new_lines if ln not in old_lines]
    assert all(ln.startswith(("tau", "gain", "delay")) for ln in changed), changed
    p = tmp_path / "m.toml"
    p.write_text(new)
    v = load_mission(p).vehicle
    assert v.delay == pytest.approx(0.09)
    assert v.model.S[0, 0] == pytest.approx(-1 / 0.6123)
    assert v.model.F[3, 3] == pytest.approx(0.98 / 0.25)


def test_write_sf_form_and_errors(tmp_path):
    text = MISSION.replace("tau = [0.5, 0.5, 0.333, 0.2]   # s",
                           "S = [-2.0, -2.0, -3.0, -5.0]\nF = [2.0, 2.0, 3.0, 5.0]")
    new = update_mission_text(text, {"y": _fit("y", 0.4, 0.8)}, tmp_path / "m.toml", False)
    data = tomllib.loads(new)["vehicle"]
    assert data["S"] == [-2.0, -2.5, -3.0, -5.0] and data["F"] == [2.0, 2.0, 3.0, 5.0]
    assert "tau" not in data and "delay" not in data
    with pytest.raises(WriteError, match="cannot parse TOML"):
        update_mission_text("[vehicle\n", {"y": _fit("y", 0.4, 0.8)}, tmp_path / "m.toml", False)


def test_cli_bad_input_exit_2(tmp_path):
    runner = CliRunner()
    bad = tmp_path / "x.tlog"
    bad.write_bytes(b"\x00garbage" * 10)
    r = runner.invoke(app, ["identify", str(bad)])
    assert r.exit_code == 2 and "x.tlog" in r.output
    r = runner.invoke(app, ["identify", str(tmp_path / "missing")])
    assert r.exit_code == 2 and "no such file" in r.output
    r = runner.invoke(app, ["identify", str(bad), "--axes", "x,w"])
    assert r.exit_code == 2 and "unknown axis 'w'" in r.output


# ------------------------------------------------------------ real flights of the bundled mock


def _fly(mission: str, out: Path, *mock_opts: str) -> Path:
    """Fly the bundled mission in lockstep (as fast as the CPU allows, the same every run)."""
    cmd = [sys.executable, "-m", "gcs.cli", "run", str(ROOT / "missions" / mission),
           "--headless", "--lockstep", "--out", str(out), "--quiet"]
    for o in mock_opts:
        cmd += ["--mock-option", o]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out


def _identify(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli", "identify", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=200)


@pytest.mark.integration
@pytest.mark.slow
def test_identify_real_flights_on_the_model_plant(tmp_path):
    """The mock's default plant IS the mission's model (tau 0.5/0.5/0.333/0.2, gain 1).

    The circle flies at constant forward speed and yaw rate and constant height: it does not
    excite any axis beyond its start, so every axis is refused — correct behaviour, a circle is
    no identification flight. The waypoint mission (speed changes at the corners, look-at yaw)
    excites x, y and yaw: the fit recovers the truth with a ~0 delay. Its climbs (1 m up, 0.5 m
    down) excite z only marginally (command std ~0.05 m/s, at the refusal threshold): z must
    then be either fitted right or refused for lack of excitation, never fitted wrong."""
    circle = _fly("circle.toml", tmp_path / "circle")
    r = _identify(str(circle), "--json", str(tmp_path / "c.json"))
    assert r.returncode == 1, r.stdout + r.stderr
    c = json.loads((tmp_path / "c.json").read_text())
    assert c["axes"] == {} and set(c["refused"]) == {"x", "y", "z", "yaw"}
    # refused for want of excitation: too little variation, or none at all (a constant height)
    assert all("does not excite" in why or "no training data" in why
               for why in c["refused"].values()), c["refused"]

    # in lockstep: on the wall clock a CPU-starved moment delayed a setpoint's effect at the
    # vehicle (31 ms p95 at --speed 4, 14 ms at --speed 2, docs/identify.md), which moved the
    # barely excited z axis's fitted tau by 4 %; in lockstep no such jitter exists
    wp = _fly("waypoints.toml", tmp_path / "wp")
    mission = tmp_path / "wp.toml"
    mission.write_text((ROOT / "missions" / "waypoints.toml").read_text())
    r = _identify(str(wp), "--delay", "--json", str(tmp_path / "w.json"),
                  "--write", str(mission))
    assert r.returncode == 0, r.stdout + r.stderr
    # "[vehicle]" not eaten as console markup (Rich may fold the long path: compare unspaced)
    assert f"updated[vehicle]of{mission}" in "".join(r.stdout.split())
    w = json.loads((tmp_path / "w.json").read_text())
    truth = {"x": 0.5, "y": 0.5, "z": 0.333, "yaw": 0.2}
    assert {"x", "y", "yaw"} <= set(w["axes"])
    if "z" in w["refused"]:
        assert "does not excite z" in w["refused"]["z"]
        del truth["z"]
    assert set(w["axes"]) == set(truth)
    for ax, tau in truth.items():
        assert w["axes"][ax]["tau_s"] == pytest.approx(tau, rel=0.03)
        assert w["axes"][ax]["gain"] == pytest.approx(1.0, rel=0.03)
        assert 0.0 <= w["axes"][ax]["delay_s"] < 0.03
        assert w["axes"][ax]["r2"] > 0.99
        # the model is the plant: its prediction over the 1-s horizon drifts by millimetres
        assert w["axes"][ax]["horizon_error"] < 0.02 and w["axes"][ax]["horizon_s"] == 1.0
    assert "obstacle_margin" in mission.read_text()
    assert 0.0 <= load_mission(mission).controller.obstacle_margin <= 0.02
    v = load_mission(mission).vehicle
    assert -1 / v.model.S[0, 0] == pytest.approx(w["axes"]["x"]["tau_s"], rel=1e-3)
    assert v.takeoff_altitude == 1.5 and np.all(v.model.u_max == 1.0)  # untouched keys
    assert mission.read_text().startswith((ROOT / "missions" / "waypoints.toml")
                                          .read_text().splitlines()[0])
    assert math.isfinite(v.delay)


# ------------------------------------------------------------ the tlog reader on a written tlog


def _write_tlog(path: Path, speed: float = 4.0) -> None:
    """A PX4-like vehicle (sysid 1) in OFFBOARD at 2 m facing north (ENU yaw 90 deg), 50 Hz
    telemetry, a GCS (255) sending 20 Hz LOCAL_NED velocity setpoints north 0.8 m/s for 3 s,
    then a position setpoint (input unknown from then on), then BODY_NED forward 0.5 m/s.
    Wall stamps run 1/speed of vehicle time; the vehicle's velocity = the command (so the
    command and the measured body velocity can be compared directly)."""
    from pymavlink.dialects.v20 import common as mavlink2

    from mavcommon.tlog import TlogWriter

    veh = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    w = TlogWriter(path)
    wall0 = 1.7e9
    for k in range(0, 600):  # 12 s of vehicle time at 50 Hz
        t = k * 0.02
        wall = wall0 + t / speed
        if k % 10 == 0:
            hb = veh.heartbeat_encode(2, 12, 0x9D, 0x00060000, 4)
            w.write_frame(hb.pack(veh), wall)
        v_north = 0.8 if t < 6.0 else 0.0
        v_east = 0.5 if t >= 8.0 else 0.0  # facing north, east is body right
        lpn = veh.local_position_ned_encode(int(t * 1000), 0, 0, -2.0, v_north, v_east, 0.0)
        w.write_frame(lpn.pack(veh), wall + 0.001)
        att = veh.attitude_encode(int(t * 1000), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # NED yaw 0
        w.write_frame(att.pack(veh), wall + 0.002)
        if k % 2 == 0:  # 25 Hz setpoints
            if t < 6.0:
                sp = gcs.set_position_target_local_ned_encode(
                    0, 1, 1, 1, 0x05C7, 0, 0, 0, 0.8, 0.0, 0.0, 0, 0, 0, 0, 0.0)
            elif t < 8.0:
                sp = gcs.set_position_target_local_ned_encode(
                    0, 1, 1, 1, 0x0DF8, 1.0, 2.0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0)
            else:  # BODY_NED forward 0 / right 0.5 while facing north -> east 0.5
                sp = gcs.set_position_target_local_ned_encode(
                    0, 1, 1, 8, 0x05C7, 0, 0, 0, 0.0, 0.5, 0.0, 0, 0, 0, 0, 0.0)
            w.write_frame(sp.pack(gcs), wall + 0.003)
    w.close()


def test_tlog_reader_frames_time_mapping_and_unknown_inputs(tmp_path):
    from gcs.identify.data import read_flight

    p = tmp_path / "t.tlog"
    _write_tlog(p)
    fd = read_flight(p)
    assert fd.n_setpoints == 300
    seg = fd.segments[0]
    # facing north (NED yaw 0 = ENU 90 deg): north 0.8 m/s is body forward (FLU x)
    sel = (seg.t > 1.0) & (seg.t < 5.0)
    assert np.allclose(seg.v[sel, 0], 0.8) and np.allclose(seg.v[sel, 1], 0.0)
    u = seg.inp.mean(seg.t[sel] - 0.01, seg.t[sel] + 0.01)
    assert np.allclose(u[:, 0], 0.8) and np.allclose(u[:, 1:], 0.0)
    # the position setpoint from 6 s makes the input unknown until the BODY_NED ones resume
    assert np.all(np.isnan(seg.inp.mean(np.array([6.5]), np.array([7.5]))))
    # BODY_NED right 0.5 (FRD) = FLU y -0.5; measured: east 0.5 while facing north = right
    late = (seg.t > 9.0) & (seg.t < 11.0)
    assert np.allclose(seg.inp.mean(seg.t[late], seg.t[late] + 0.02)[:, 1], -0.5)
    assert np.allclose(seg.v[late, 1], -0.5)
    # wall stamps at 1/4 of vehicle time: setpoints mapped to vehicle time (within a sample)
    assert seg.inp.t[0] == pytest.approx(0.0, abs=0.03)
    assert seg.inp.t[-1] == pytest.approx(11.96, abs=0.03)


@pytest.mark.parametrize("args,words", [
    ([], "give RUN_DIR_OR_TLOG... or --fly MISSION"),
    (["x.tlog", "--fly", "missions/circle.toml"], "give no RUN_DIR_OR_TLOG"),
    (["x.tlog", "--connect", "udpin:127.0.0.1:1"], "apply to --fly only"),
    (["--fly", "missions/circle.toml", "--mock-option", "plant"], "KEY=VALUE"),
    (["--fly", "missions/nonexistent.toml"], "cannot read"),
    (["--fly", "missions/circle.toml", "--write", "missions/nonexistent.toml"],
     "--write: "),  # the mission to update is read before anything flies
])
def test_identify_fly_bad_invocations_exit_2_before_flying(args: list[str], words: str) -> None:
    from gcs.cli import app

    root = Path(__file__).resolve().parents[2]
    args = [str(root / a) if a.startswith("missions/") else a for a in args]
    res = CliRunner().invoke(app, ["identify", *args])
    assert res.exit_code == 2, res.output
    assert words in res.output, res.output
