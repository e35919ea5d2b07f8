"""`gcs identify --fly` against the real bundled sitl-mock (a subprocess over 127.0.0.1).

The truth is the mock's plant: with ``--plant model`` (the default) it integrates the mission's
own [vehicle] model, so the fitted tau and gain must recover the mission's values. The flight's
bounds are checked on what the mock says its true plant did (its state.csv) and on the
setpoints it accepted (setpoints.csv), not on the station's own opinion.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
CIRCLE = ROOT / "missions" / "circle.toml"
SPEED = float(os.environ.get("GCS_TEST_SPEED", "5"))

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"]
                                     if env.get("PYTHONPATH") else "")
    return env


def _identify(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli", "identify", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout, env=_env())


def _csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_excitation_flight_on_the_model_plant_recovers_the_model(tmp_path: Path) -> None:
    out, js = tmp_path / "run", tmp_path / "fit.json"
    p = _identify("--fly", str(CIRCLE), "--lockstep", "--delay", "--out", str(out),
                  "--json", str(js))
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    mission = load_mission(CIRCLE)
    model = mission.vehicle.model
    tau_true = -1.0 / np.diag(model.S)
    gain_true = np.diag(model.F) * tau_true
    fit = json.loads(js.read_text())["axes"]
    for i, ax in enumerate(("x", "y", "z", "yaw")):
        assert ax in fit, f"{ax} refused: {json.loads(js.read_text())['refused']}"
        assert abs(fit[ax]["tau_s"] / tau_true[i] - 1) < 0.05, (ax, fit[ax], tau_true[i])
        assert abs(fit[ax]["gain"] / gain_true[i] - 1) < 0.05, (ax, fit[ax], gain_true[i])
        assert fit[ax]["r2"] > 0.9, (ax, fit[ax])
    # bounds, from the mock's own records: every accepted setpoint within u_max, the true
    # plant inside the geofence and near the hover point while in OFFBOARD
    summary = json.loads((out / "summary.json").read_text())
    assert summary["result"] == "completed", summary["reason"]
    exc = summary["excitation"]
    sps = _csv(out / "mock" / "setpoints.csv")
    assert len(sps) > 1000
    state = _csv(out / "mock" / "state.csv")
    u_max = np.asarray(model.u_max, float)
    u = np.array([[float(r[k]) for k in ("ux", "uy", "uz", "upsi")] for r in state])
    assert np.all(np.abs(u) <= u_max + 1e-6), np.abs(u).max(axis=0)
    pos = np.array([[float(r[k]) for k in ("x", "y", "z")] for r in state])
    lo, hi = mission.safety.geofence_min, mission.safety.geofence_max
    assert np.all(pos >= lo - 1e-9) and np.all(pos <= hi + 1e-9)
    off = np.array([r["mode"] == "OFFBOARD" and float(r["z"]) > 1.0 for r in state])
    hover = np.asarray(exc["hover_enu"][:3], float)
    excursion = np.abs(pos[off] - hover).max(axis=0)
    assert np.all(excursion <= np.asarray(exc["excursion"][:3], float) + 0.05), excursion
    assert excursion.max() > 0.2  # it did move: an excitation, not a hover


def test_identify_fly_refuses_an_excitation_the_limits_cannot_hold(tmp_path: Path) -> None:
    """A 0.2 m tracking-error limit leaves no room for an excitation worth fitting: refused
    with the reason after the take-off, nothing excited, landed."""
    text = CIRCLE.read_text().replace("[plan]", "[safety]\nmax_tracking_error = 0.2\n\n[plan]")
    mission = tmp_path / "tight.toml"
    mission.write_text(text)
    p = _identify("--fly", str(mission), "--lockstep", "--out",
                  str(tmp_path / "run"))
    assert p.returncode == 1, p.stdout[-2000:] + p.stderr[-2000:]
    assert "fits around the hover point" in (p.stdout + p.stderr)
    rows = _csv(tmp_path / "run" / "control.csv")
    assert not [r for r in rows if r["phase"] == "excite"]
    state = _csv(tmp_path / "run" / "mock" / "state.csv")
    assert state[-1]["armed"] == "0" and float(state[-1]["z"]) < 0.05  # it landed


def _sim_rms(fd, i: int, tau: float, gain: float, delay: float,  # noqa: ANN001
             skip: list[tuple[float, float]] = ()) -> float:  # type: ignore[assignment]
    """Open-loop simulation error (RMS) of tau v' = -v + gain u(t - delay) on axis ``i`` over
    every piece of the flight where the input is known 0.5 s back (the same samples for any
    delay up to that), leaving out the intervals in the ``skip`` windows (vehicle s)."""
    from gcs.identify.fit import simulate

    a = float(np.exp(-fd.dt / tau))
    b = (1.0 - a) * gain
    sq, n_all = 0.0, 0
    for seg in fd.segments:
        t = seg.t
        if len(t) < 3:
            continue
        ok = seg.inp.known(t[:-1] - 0.5, t[1:])
        for t0, t1 in skip:
            ok &= (t[1:] < t0) | (t[:-1] > t1)
        n = 0
        while n < len(ok):
            if not ok[n]:
                n += 1
                continue
            m = n
            while m < len(ok) and ok[m]:
                m += 1
            if m - n >= 25:
                ub = seg.inp.mean(t[n:m] - delay, t[n + 1:m + 1] - delay)[:, i]
                v = simulate(float(seg.v[n, i]), ub, a, b)
                e = v - seg.v[n:m + 1, i]
                sq += float(np.sum(e ** 2))
                n_all += len(e)
            n = m
    return float(np.sqrt(sq / n_all))


def test_excitation_flight_on_the_px4_plant_fits_it_better_than_the_default_model(
    tmp_path: Path,
) -> None:
    """On the vehicle-like plant (second order + 5 s creep + 0.1 s delay, not the model) the
    fit cannot be exact. Its dynamic part (tau, gain_dynamic, delay) must describe the
    flight's changing commands (everything but the orbits) far better than the default model
    does and find at least the plant's 0.1 s transport delay on the horizontal axes; the
    reported gain of x and y, from the orbits' steady stretches, must be the plant's
    steady-state gain 1 (within 5 %: the 20 s lap's window sees 94 % of the 5 s creep, so
    0.975 is expected), not the fast mode's 0.57-0.62."""
    from gcs.identify.data import read_flight
    from gcs.record import read_control_csv

    out, js = tmp_path / "run", tmp_path / "fit.json"
    p = _identify("--fly", str(CIRCLE), "--lockstep", "--delay", "--out", str(out),
                  "--json", str(js), "--mock-option", "plant=px4")
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    fit = json.loads(js.read_text())["axes"]
    model = load_mission(CIRCLE).vehicle.model
    tau0 = -1.0 / np.diag(model.S)
    gain0 = np.diag(model.F) * tau0
    fd = read_flight(out)
    rows = read_control_csv(out / "control.csv")
    orbits = []
    for ax in ("x", "y"):
        t_orb = rows["t_vehicle_s"][rows["status"] == f"excite:orbit:{ax}"]
        assert len(t_orb) > 100, f"no orbit on {ax}"
        orbits.append((float(t_orb.min()), float(t_orb.max())))
    for i, ax in enumerate(("x", "y", "z", "yaw")):
        f = fit[ax]
        e_fit = _sim_rms(fd, i, f["tau_s"], f["gain_dynamic"], f["delay_s"], orbits)
        e_def = _sim_rms(fd, i, float(tau0[i]), float(gain0[i]), 0.0, orbits)
        assert e_fit < 0.6 * e_def, (ax, e_fit, e_def, f)
    for ax in ("x", "y"):
        assert 0.09 <= fit[ax]["delay_s"] <= 0.35, fit[ax]
        assert fit[ax]["gain_dynamic"] < 0.9  # the fast part: 57 % + the creep's first ~1 s
        # 10 s (the second half of the 20 s lap), less when a telemetry gap (> 0.1 s, a
        # CPU-starved moment) splits the lap: seen 8.3 s
        assert fit[ax]["steady_s"] > 5.0, fit[ax]
        assert fit[ax]["gain"] == pytest.approx(1.0, abs=0.05), fit[ax]


def test_a_piece_that_drifts_toward_the_limit_is_cut_not_flown_into_it(tmp_path: Path) -> None:
    """A 0.15 m/s breeze on the px4 plant: the open-loop orbits drift the vehicle ~0.15 m/s
    from the hover point (PX4 SIH drifted alike and the flight aborted at 3.02 m). Each such
    piece is cut at CUT_FRACTION of max_tracking_error and the flight completes; the true
    plant (the mock's state.csv) never reaches the limit; the fit refuses what the drift
    spoilt rather than report it."""
    from gcs.engine.excitation import CUT_FRACTION

    out, js = tmp_path / "run", tmp_path / "fit.json"
    p = _identify("--fly", str(CIRCLE), "--lockstep", "--mock-option", "plant=px4",
                  "--mock-option", "wind=0.15,0,0", "--out", str(out), "--json", str(js))
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["result"] == "completed", summary["reason"]
    cut = summary["excitation"]["cut"]
    assert {c["piece"] for c in cut} >= {"orbit:x", "orbit:y"}, cut
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert sum(e["kind"] == "excitation_cut" for e in events) == len(cut)
    limit = load_mission(CIRCLE).safety.max_tracking_error
    for c in cut:
        assert CUT_FRACTION * limit <= c["excursion_m"] < CUT_FRACTION * limit + 0.1, c
    hover = np.asarray(summary["excitation"]["hover_enu"][:3], float)
    state = _csv(out / "mock" / "state.csv")
    off = [r for r in state if r["mode"] == "OFFBOARD"]
    dist = max(float(np.linalg.norm([float(r[k]) for k in ("x", "y", "z")] - hover))
               for r in off)
    assert CUT_FRACTION * limit < dist < limit, dist
    rows = _csv(out / "control.csv")
    assert any(r["status"].startswith("excite:cut:orbit") for r in rows)
