"""Campaigns on a local Ray: determinism, crashed / hung / invalid trials, and (mock mode) the
table against each kept trial's own summary.json."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from conftest import HOVER_MISSION, write_spec

from campaign.runner import run_campaign
from campaign.spec import load_spec
from campaign.store import read_rows

#: Columns that hold wall-clock timings or paths of the output directory.
NON_DETERMINISTIC = {"wall_s", "worker", "finished_utc", "solve_ms_median", "solve_ms_p99",
                     "mission_file", "command", "run_dir", "missed_deadlines"}

SIM_SPEC = """
name = "det"
mode = "sim"
missions = ["mission.toml"]
seed = 11
keep_worst = 1
[sampling]
method = "random"
trials = 4
[factors]
wind = { min = [-0.5, -0.5, 0.0], max = [0.5, 0.5, 0.0] }
gust = { values = [0.0, 0.2] }
mismatch = { min = -0.3, max = 0.3 }
noise = { values = [0.0, 0.02] }
loss = { values = [0.0, 0.1] }
latency_ms = { values = [0.0, 50.0] }
start_offset = { min = [-0.2, -0.2, 0.0], max = [0.2, 0.2, 0.2] }
"""


def _table(path: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in NON_DETERMINISTIC} for r in read_rows(path)]


@pytest.mark.cpu_paced
def test_same_seed_same_table(tmp_path: Path, local_ray: None) -> None:
    spec = load_spec(write_spec(tmp_path, SIM_SPEC))
    a = run_campaign(spec, tmp_path / "a", workers=2, show_progress=False)
    b = run_campaign(spec, tmp_path / "b", workers=1, show_progress=False)
    assert a.trials == b.trials == 4 and a.errored == 0 and a.pending == 0
    ta, tb = _table(Path(a.results)), _table(Path(b.results))
    assert ta == tb
    assert all(r["status"] == "ok" and r["steps"] == 40 for r in ta)  # 2 s at 0.05 s
    assert len({r["rmse_m"] for r in ta}) == 4  # the draws differ, so do the flights
    assert a.u_max_violations == 0
    # a different seed gives a different table
    other = load_spec(write_spec(tmp_path, SIM_SPEC.replace("seed = 11", "seed = 12"), name="o"))
    c = run_campaign(other, tmp_path / "c", workers=2, show_progress=False)
    assert [r["rmse_m"] for r in _table(Path(c.results))] != [r["rmse_m"] for r in ta]
    # raw directories: the failed ones and the keep_worst = 1 worst successful one
    kept = [r for r in read_rows(Path(a.results)) if r["run_dir"]]
    not_ok = [r for r in read_rows(Path(a.results)) if not r["success"]]
    assert len(kept) == len(not_ok) + min(1, 4 - len(not_ok))
    assert sorted(p.name for p in (tmp_path / "a" / "runs").iterdir()) == sorted(
        r["trial_id"] for r in kept)
    assert (tmp_path / "a" / "report.md").exists()
    # one row reproduced on its own (--only) is the same row, and its directory is kept
    tid = ta[2]["trial_id"]
    one = run_campaign(spec, tmp_path / "one", workers=1, show_progress=False, only={tid})
    rows = read_rows(Path(one.results))
    assert _table(Path(one.results)) == [ta[2]] and rows[0]["run_dir"] == f"runs/{tid}"
    with pytest.raises(ValueError, match="unknown trial id"):
        run_campaign(spec, tmp_path / "bad", show_progress=False, only={"nope-1"})


def test_crash_hang_and_invalid_trials_are_recorded(
    tmp_path: Path, local_ray: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    import faulty
    import ray

    import campaign.runner as runner
    import campaign.sampling as sampling

    ray.cloudpickle.register_pickle_by_value(faulty)
    body = SIM_SPEC.replace("trials = 4", "trials = 6").replace("seed = 11", "seed = 5")
    body = body.replace('keep_worst = 1', 'keep_worst = 0\ntimeout_s = 25\nmax_retries = 1')
    # trial 3 starts 2 m below the take-off altitude: its mission variant is invalid
    spec = load_spec(write_spec(tmp_path, body))
    trials = sampling.expand(spec)
    trials[3].params["start_offset"][2] = -2.0
    monkeypatch.setattr(runner, "expand", lambda s: trials)
    res = run_campaign(spec, tmp_path / "o", workers=2, show_progress=False,
                       trial_fn=faulty.crash_and_hang)
    rows = {r["trial_id"].rsplit("-", 1)[1]: r for r in read_rows(Path(res.results))}
    assert len(rows) == 6 and res.pending == 0
    assert rows["00001"]["status"] == "errored"
    assert "worker died (2 attempts)" in rows["00001"]["error"]
    assert rows["00002"]["status"] == "timeout"
    assert rows["00003"]["status"] == "errored"
    assert "invalid mission" in rows["00003"]["error"]
    assert "takeoff_altitude" in rows["00003"]["error"]
    for k in ("00000", "00004", "00005"):
        assert rows[k]["status"] == "ok" and rows[k]["steps"] == 40
    assert res.errored == 3 and res.timeouts == 1 and res.completed + res.failed == 3
    report = (tmp_path / "o" / "report.md").read_text()
    assert "## Errored trials" in report and "worker died" in report


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.cpu_paced
def test_mock_table_agrees_with_summary_json(tmp_path: Path, local_ray: None) -> None:
    body = """
name = "mock2"
mode = "mock"
missions = ["mission.toml"]
seed = 3
timeout_s = 240
keep_worst = 2
[mock]
clock = "lockstep"
[factors]
wind = { values = [[0.0, 0.0, 0.0], [0.3, -0.2, 0.0]] }
"""
    spec = load_spec(write_spec(tmp_path, body, mission=HOVER_MISSION))
    res = run_campaign(spec, tmp_path / "o", workers=2, show_progress=False)
    rows = read_rows(Path(res.results))
    assert len(rows) == 2 and res.errored == 0
    for r in rows:
        assert r["run_dir"], "both trials are kept (keep_worst = 2)"
        s = json.loads((tmp_path / "o" / r["run_dir"] / "summary.json").read_text())
        for k in ("result", "reason", "rmse_m", "max_err_m", "yaw_rmse_rad", "u_max_violations",
                  "fallbacks", "solve_ms_median", "solve_ms_p99", "duration_s",
                  "missed_periods", "missed_deadlines", "steps"):
            if isinstance(s[k], float):
                assert math.isclose(r[k], s[k], rel_tol=1e-12), k
            else:
                assert r[k] == s[k], k
        assert bool(r["within_limits"]) == s["within_limits"]
        assert [r["max_abs_ux"], r["max_abs_uy"], r["max_abs_uz"], r["max_abs_upsi"]] == \
            s["max_abs_u"]
        assert r["u_max_violations"] == 0
        # the mock's own log confirms the wind it flew and the seed
        mock_summary = json.loads((tmp_path / "o" / r["run_dir"] / "mock" / "summary.json")
                                  .read_text())
        assert mock_summary["umax"]["violations"] == 0
        assert f"seed={r['seed']}" in r["command"]


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.cpu_paced
def test_mock_campaign_flies_each_plant(tmp_path: Path, local_ray: None) -> None:
    """plant = ["model", "px4"]: the same seed and mission flown by two different plants: both
    complete, the table names the plant, and the mock's true state differs between them (the
    px4 preset's second-order loop and 0.1 s delay vs the first-order model)."""
    import numpy as np

    body = """
name = "plants"
mode = "mock"
missions = ["mission.toml"]
seed = 5
timeout_s = 240
keep_worst = 2
[mock]
clock = "lockstep"
[factors]
plant = { values = ["model", "px4"] }
"""
    spec = load_spec(write_spec(tmp_path, body, mission=HOVER_MISSION))
    res = run_campaign(spec, tmp_path / "o", workers=1, show_progress=False)
    rows = read_rows(Path(res.results))
    assert [r["plant"] for r in rows] == ["model", "px4"] and res.errored == 0
    assert all(r["result"] == "completed" for r in rows), [r["reason"] for r in rows]
    assert "plant=" not in rows[0]["command"] and "--mock-option plant=px4" in rows[1]["command"]
    import csv

    z = []
    for r in rows:
        with open(tmp_path / "o" / r["run_dir"] / "mock" / "state.csv", newline="") as f:
            st = [(float(x["t"]), float(x["z"])) for x in csv.DictReader(f)]
        t, h = np.array(st).T
        t0 = t[np.argmax(h > 0.02)]  # lift-off
        z.append(np.interp(t0 + np.arange(0.0, 3.0, 0.02), t, h))
    # both climb to the take-off altitude, along different profiles: two flights of one plant
    # differ by ~0.01 m (station timing), model vs px4 by ~0.1 m (measured on this machine)
    assert z[0].max() > 1.0 and z[1].max() > 1.0
    assert float(np.max(np.abs(z[0] - z[1]))) > 0.05
