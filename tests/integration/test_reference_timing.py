"""Reference timing in flight: the paper mission under wind, gusts, 20 % loss and 50 ms latency
against the real sitl-mock, with the default start ramp and progress governor.

Without the governor this flight aborts on its 1.5 m tracking-error limit (docs/identify.md,
"Reference timing"): on the upwind leg the reference runs through the obstacle faster than the
vehicle can go round it at u_max. The checks read the station's record (control.csv,
summary.json) and the mock's own witness of what it was commanded (mock/setpoints.csv).
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_gcs_flight import ROOT, _env

from gcs.mission import load_mission
from gcs.record import read_control_csv

PAPER = ROOT / "missions" / "paper_obstacle.toml"

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_paper_mission_completes_in_wind_gusts_loss_and_latency(tmp_path: Path) -> None:
    mission = load_mission(PAPER)
    out = tmp_path / "run"
    args = [sys.executable, "-m", "gcs.cli", "run", str(PAPER), "--headless", "--quiet",
            "--lockstep", "--out", str(out)]
    # seed: the mock's gust and loss draws start from the same state each run (the gust history
    # spread the peak error over 1.26-1.49 m in 13 unseeded runs; seeded, 1.31 m twice); what
    # is left to vary is the machine's timing
    for m in ("wind=0.5,0.3,0", "gust=0.3", "loss=0.2", "latency_ms=50", "seed=1"):
        args += ["--mock-option", m]
    p = subprocess.run(args, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=400)
    summary = json.loads((out / "summary.json").read_text())
    assert p.returncode == 0 and summary["result"] == "completed", (
        summary.get("reason"), p.stderr[-2000:])
    limit = mission.safety.max_tracking_error
    assert summary["max_err_m"] < limit
    assert all(c is not None and c > 0.0 for c in summary["min_clearance_m"])  # never inside

    c = read_control_csv(out / "control.csv")
    track = c["phase"] == "track"
    t_ref, t_nom, rate = c["t_ref_s"][track], c["t_nominal_s"][track], c["ref_rate"][track]
    timing = mission.plan.timing
    # the reference clock: monotone, at a rate in [0, 1] (>= r_min after the start ramp),
    # flown to the planned length, and the time it lost is in the summary
    assert np.all(np.diff(t_ref) >= 0.0) and np.all((rate >= 0.0) & (rate <= 1.0))
    assert np.all(rate[t_nom > timing.start_ramp_s + 0.1] >= timing.min_rate - 1e-9)
    assert t_ref[-1] >= mission.plan.track_duration_s - 2 * mission.controller.delta
    lost = summary["reference_time_lost_s"]
    assert lost == pytest.approx(t_nom[-1] - t_ref[-1], abs=1e-6)
    assert lost > timing.start_ramp_s / 2  # the ramp's T/2, and the governor waited
    assert np.min(rate[t_nom > timing.start_ramp_s + 0.1]) < 1.0

    # the vehicle's witness: every offboard velocity setpoint it received within u_max
    with open(out / "mock" / "setpoints.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["mode"] == "OFFBOARD"]
    assert len(rows) > 100
    u = np.array([[float(r[k]) for k in ("u_fwd", "u_left", "u_up", "u_yawrate")]
                  for r in rows])
    u_max = np.asarray(mission.vehicle.model.u_max, dtype=float)
    assert np.all(np.abs(u) <= u_max * (1 + 1e-6)), np.abs(u).max(axis=0)
    assert summary["u_max_violations"] == 0
