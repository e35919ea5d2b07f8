"""A campaign killed mid-run resumes without redoing finished trials; the same campaign on a
Ray cluster started with `ray start --head` on localhost gives the local table."""

from __future__ import annotations

import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import RAY_BIN, REPO, kill_ray_under, ray_pids_under, write_spec

from campaign.runner import run_campaign
from campaign.spec import load_spec
from campaign.store import read_rows

SPEC = """
name = "resume"
mode = "sim"
missions = ["mission.toml"]
seed = 21
[sampling]
method = "random"
trials = 10
[factors]
wind = { min = [-0.5, -0.5, 0.0], max = [0.5, 0.5, 0.0] }
mismatch = { min = -0.3, max = 0.3 }
noise = { values = [0.0, 0.02] }
"""
NON_DETERMINISTIC = {"wall_s", "worker", "finished_utc", "solve_ms_median", "solve_ms_p99",
                     "mission_file", "command", "run_dir", "missed_deadlines"}


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"]
                                     if env.get("PYTHONPATH") else "")
    return env


def _count(db: Path) -> int:
    try:
        conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
        try:
            return int(conn.execute("SELECT COUNT(*) FROM trials").fetchone()[0])
        finally:
            conn.close()
    except sqlite3.Error:
        return 0


#: trials of the resume test: enough that a kill after the third commit lands mid-campaign even
#: on an idle machine, where a short sim trial takes a fraction of a second (seen with 10: all
#: committed before the poll saw 3)
RESUME_TRIALS = 40


@pytest.mark.slow
def test_resume_after_kill(tmp_path: Path, private_ray_tmp: Path) -> None:
    spec = write_spec(tmp_path, SPEC.replace("trials = 10", f"trials = {RESUME_TRIALS}"))
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "gcs.cli", "campaign", str(spec), "--out", str(out),
           "--workers", "1", "--quiet"]
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    db = out / "results.sqlite"
    try:
        deadline = time.monotonic() + 240
        while _count(db) < 3 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        assert _count(db) >= 3, "the campaign did not commit 3 trials in time"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # driver and its local Ray, no clean-up
        proc.wait(timeout=30)
        kill_ray_under(private_ray_tmp)  # any of its Ray that left the process group
    first = {r["trial_id"]: r for r in read_rows(db)}
    assert 3 <= len(first) < RESUME_TRIALS, "killed before the end"
    # a new run into the same directory without --resume is refused (exit 2)
    res = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "--resume" in res.stderr
    res = subprocess.run([*cmd, "--resume", "--json", str(tmp_path / "s.json")], env=_env(),
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    rows = {r["trial_id"]: r for r in read_rows(db)}
    assert len(rows) == RESUME_TRIALS
    for tid, r in first.items():  # finished trials were not run again
        assert rows[tid]["finished_utc"] == r["finished_utc"]
        assert rows[tid]["worker"] == r["worker"] and rows[tid]["wall_s"] == r["wall_s"]
    import json

    s = json.loads((tmp_path / "s.json").read_text())
    assert s["trials"] == RESUME_TRIALS and s["pending"] == 0
    assert s["ran"] == RESUME_TRIALS - len(first)
    assert s["completed"] + s["failed"] + s["errored"] == RESUME_TRIALS
    assert s["results"] == str(db)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
def test_cluster_table_equals_local_table(tmp_path: Path, private_ray_tmp: Path) -> None:
    spec = load_spec(write_spec(tmp_path, SPEC.replace("trials = 10", "trials = 4")))
    local = run_campaign(spec, tmp_path / "local", workers=2, show_progress=False)
    port = _free_port()
    try:
        subprocess.run([RAY_BIN, "start", "--head", f"--port={port}", "--num-cpus=2",
                        "--node-ip-address=127.0.0.1", "--include-dashboard=false",
                        "--disable-usage-stats"],
                       env=_env(), check=True, capture_output=True, timeout=120)
        assert ray_pids_under(private_ray_tmp), "the cluster runs under the test's own dir"
        cl = run_campaign(spec, tmp_path / "cluster", workers=2, address=f"127.0.0.1:{port}",
                          show_progress=False)
    finally:
        kill_ray_under(private_ray_tmp)  # `ray stop` would end every Ray on the machine
    assert cl.workers == 2 and cl.errored == 0 and cl.trials == 4
    def strip(rows: list[dict]) -> list[dict]:
        return [{k: v for k, v in r.items() if k not in NON_DETERMINISTIC} for r in rows]
    assert strip(read_rows(Path(cl.results))) == strip(read_rows(Path(local.results)))
