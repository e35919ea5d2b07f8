"""Flight record (gcs.record) and `gcs report` on a synthetic run: a vehicle flying the
paper mission's circle at a known constant offset, so every metric has a hand-computed value."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs.mission import load_mission
from gcs.record import FlightRecord, StepRow, read_control_csv, read_events
from gcs.report import PLOTS, make_report

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions" / "paper_obstacle.toml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def synthetic_run(run_dir: Path, offset_z: float = 0.1, yaw_off: float = 0.05, steps: int = 200):
    """Log ``steps`` control steps of a vehicle sitting ``offset_z`` m above the reference
    with a ``yaw_off`` rad heading error; inputs 0.5 u_max on u_x, one fallback."""
    mission = load_mission(PAPER)
    rec = FlightRecord(run_dir, mission)
    d = mission.controller.delta
    for k in range(steps):
        t = k * d
        r = mission.reference.sample(t)
        x = np.concatenate([r.eta + [0, 0, offset_z, yaw_off], np.zeros(4)])
        u = np.array([0.5, 0.0, 0.0, 0.0]) * mission.vehicle.model.u_max
        rec.log_step(
            StepRow(
                step=k + 1,
                t_vehicle_s=100.0 + t,
                t_ref_s=t,
                phase="track",
                x=x,
                ref_eta=r.eta,
                ref_eta_dot=r.eta_dot,
                u_sent=u,
                u_nmpc=u,
                h=u,
                V=0.5 * offset_z**2,
                margin=0.0,
                solve_ms=1.0 + (k % 10),
                iterations=3,
                status="ok",
                fallback=(k == 7),
                fallback_reason="test" if k == 7 else "",
                deadline_missed=False,
                safety_action="continue",
                age_vehicle_s=0.01,
                age_wall_s=0.002,
            )
        )
    rec.log_event("tracking", "tracking started", 100.0)
    summary = rec.write_summary("completed", "mission flown")
    rec.close()
    return mission, summary


def test_metrics_match_the_known_offsets(tmp_path):
    mission, s = synthetic_run(tmp_path / "run", offset_z=0.1, yaw_off=0.05, steps=200)
    assert s["rmse_m"] == pytest.approx(0.1)
    assert s["max_err_m"] == pytest.approx(0.1)
    assert s["yaw_rmse_rad"] == pytest.approx(0.05)
    assert s["max_abs_u"] == pytest.approx([0.5, 0.0, 0.0, 0.0])
    assert s["u_max"] == [1.0, 1.0, 1.0, 1.0]
    assert s["u_max_violations"] == 0 and s["fallbacks"] == 1
    assert s["solve_ms_median"] == pytest.approx(5.5)  # 1..10 ms, evenly
    assert s["duration_s"] == pytest.approx(199 * mission.controller.delta)
    # obstacle: the sphere centre lies on the circle at the reference altitude; the vehicle
    # passes 0.1 m above the centre -> clearance 0.1 - 0.3 = -0.2 m at the closest sample
    # (a quarter lap in, t = 5 s = step 100, is sampled exactly): 0.1 - 0.3 = -0.2 m
    assert s["min_clearance_m"][0] == pytest.approx(-0.2, abs=1e-6)


def test_files_are_readable_and_mission_copied(tmp_path):
    synthetic_run(tmp_path / "run", steps=50)
    run = tmp_path / "run"
    assert (run / "mission.toml").read_text() == PAPER.read_text()
    cols = read_control_csv(run / "control.csv")
    assert len(cols["t_ref_s"]) == 50
    assert np.all(np.isfinite(cols["pos_err_m"]))
    with open(run / "control.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert "clearance_pole-top_m" in header and "sent_u_psi" in header
    ev = read_events(run / "events.jsonl")
    assert ev[0]["kind"] == "tracking" and ev[0]["t_vehicle_s"] == 100.0
    s = json.loads((run / "summary.json").read_text())
    assert s["result"] == "completed"


def test_torn_last_lines_are_tolerated(tmp_path):
    synthetic_run(tmp_path / "run", steps=20)
    run = tmp_path / "run"
    with open(run / "control.csv", "a") as fh:
        fh.write("21,101.0,1.0,tra")  # a row cut by a kill
    with open(run / "events.jsonl", "a") as fh:
        fh.write('{"kind": "mo')
    assert len(read_control_csv(run / "control.csv")["t_ref_s"]) == 20
    assert len(read_events(run / "events.jsonl")) == 1


def test_summary_rejects_unknown_result(tmp_path):
    rec = FlightRecord(tmp_path / "run", load_mission(PAPER))
    with pytest.raises(ValueError, match="completed"):
        rec.write_summary("maybe", "")
    rec.close()


def test_report_writes_pngs_and_markdown(tmp_path):
    _, s = synthetic_run(tmp_path / "run")
    out = make_report(tmp_path / "run")
    md = out.read_text()
    for png in PLOTS:
        data = (tmp_path / "run" / png).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 5000, png
        assert f"]({png})" in md
    assert "**Result: completed**" in md
    assert f"{s['rmse_m']:.3f}" in md
    assert "pole-top" in md and f"{s['min_clearance_m'][0]:.3f}" in md


def test_report_of_a_killed_run_without_summary(tmp_path):
    synthetic_run(tmp_path / "run", steps=30)
    (tmp_path / "run" / "summary.json").unlink()
    md = make_report(tmp_path / "run").read_text()
    assert "no summary.json" in md


def test_report_says_when_the_record_is_incomplete(tmp_path):
    """A summary whose record section says a file stopped (a full disk, issue 26 item 4):
    the report says so at its top, with the file, the vehicle time and the error."""
    import json

    synthetic_run(tmp_path / "run", steps=30)
    path = tmp_path / "run" / "summary.json"
    s = json.loads(path.read_text())
    assert s["record"]["complete"] is True
    s["record"] = {"complete": False, "failed_files": ["telemetry.tlog"], "dropped_writes": 12,
                   "first_failure": {"file": "telemetry.tlog", "t_vehicle_s": 12.5,
                                     "error": "[Errno 28] No space left on device"}}
    path.write_text(json.dumps(s))
    md = make_report(tmp_path / "run").read_text()
    assert ("**Record incomplete**: telemetry.tlog stopped at vehicle time 12.5 s ([Errno 28] "
            "No space left on device); 12 writes dropped after it.") in md


def test_report_cli(tmp_path):
    synthetic_run(tmp_path / "run", steps=30)
    proc = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "report", str(tmp_path / "run")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == str(tmp_path / "run" / "report.md")
    bad = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "report", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "no control.csv" in bad.stderr


def test_nan_solve_time_is_left_out(tmp_path):
    mission = load_mission(PAPER)
    rec = FlightRecord(tmp_path / "run", mission)
    r = mission.reference.sample(0.0)
    x = np.concatenate([r.eta, np.zeros(4)])
    for k, ms in enumerate([2.0, math.nan, 4.0]):
        rec.log_step(
            StepRow(
                k,
                k * 0.05,
                k * 0.05,
                "track",
                x,
                r.eta,
                r.eta_dot,
                None,
                np.zeros(4),
                np.zeros(4),
                0.0,
                0.0,
                ms,
                0,
                "x",
                False,
                "",
                False,
                "continue",
                0.0,
                0.0,
            )
        )
    s = rec.write_summary("aborted", "test")
    rec.close()
    assert s["solve_ms_median"] == pytest.approx(3.0)
    assert s["max_abs_u"] == [0.0, 0.0, 0.0, 0.0]  # nothing was sent
