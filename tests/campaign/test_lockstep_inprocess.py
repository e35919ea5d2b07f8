"""A lockstep mock-mode trial flies in the worker's own process (campaign.lockstep_trial), and
its row's ``command`` (``gcs run ... --lockstep`` as a process of its own) flies the same
flight: the same control.csv, summary and tlog payloads (gcs.testing.compare_flights)."""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from pathlib import Path

from campaign.runner import _Recorder
from campaign.sampling import expand
from campaign.spec import parse_spec
from campaign.store import ResultsStore
from campaign.trial import run_trial
from gcs.testing import compare_flights

ROOT = Path(__file__).resolve().parents[2]
SPEC = """
name = "inproc"
mode = "mock"
missions = ["{mission}"]
seed = 5
[sampling]
method = "random"
trials = 1
[mock]
clock = "lockstep"
[factors]
wind = {{ min = [-0.4, -0.4, 0.0], max = [0.4, 0.4, 0.0] }}
noise = {{ values = [0.02] }}
gust = {{ values = [0.1] }}
"""


def test_an_inprocess_trial_is_its_command(tmp_path: Path) -> None:
    spec = parse_spec(SPEC.format(mission=ROOT / "missions" / "paper_obstacle.toml"),
                      tmp_path / "spec.toml")
    out = tmp_path / "c"
    store = ResultsStore(out / "results.sqlite", spec, False, spec.controller_keys)
    rec = _Recorder(out, spec, store, 1)
    (trial,) = expand(spec)
    rec.prepare(trial, True)
    row = run_trial(rec.tasks[trial.trial_id])
    store.close()
    assert row["status"] == "ok" and row["result"] == "completed", row
    assert (row["vehicle_u_max_excess"], row["armed_obstacle_entries"]) == (0, 0)
    assert row["record_problems"] is None and row["vehicle_log_problems"] is None
    assert row["min_clearance_armed_m"] > 0.0 and row["exit_code"] == 0
    args = shlex.split(rec.commands[trial.trial_id][2])
    assert args[:2] == ["gcs", "run"] and "--lockstep" in args
    again = tmp_path / "again"
    args[args.index("--out") + 1] = str(again)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH")
                                     else "")
    proc = subprocess.run([sys.executable, "-m", "gcs.cli", *args[1:], "--quiet"], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert compare_flights(rec.tasks[trial.trial_id].run_dir, again) == []
