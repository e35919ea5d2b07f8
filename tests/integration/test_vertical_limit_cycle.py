"""The circle on the mock's real-vehicle plants, in lockstep: no vertical limit cycle.

On ArduCopter SITL the circle with the earlier input weight R = 0.1 flew a vertical limit
cycle (u_z banging between +-u_max about every 2 s, +-0.12 m of height: all of the circle's
0.08 m RMSE; docs/sitl.md "The input weight R"). The mock's ``arducopter`` and ``px4`` plants
reproduce it, so the default suite catches it: with R = 0.1 the vehicle's own setpoint log
(mock/setpoints.csv) shows u_up at the bound in 30-35 % of the tracking, and the true height
(mock/state.csv) swings; with the mission default both are gone. Judged from the vehicle's
records over the tracking window of the station's control.csv.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from gcs.testing import fly_lockstep

ROOT = Path(__file__).resolve().parents[2]
CIRCLE = ROOT / "missions" / "circle.toml"

pytestmark = [pytest.mark.integration]


def _vertical(run: Path) -> tuple[float, float]:
    """(fraction of the tracking's accepted setpoints with |u_up| >= 0.95 u_max, std of the
    true height over the tracking, m), from the mock's own logs."""
    with open(run / "control.csv", newline="") as fh:
        track = [r for r in csv.DictReader(fh) if r["phase"] == "track"]
    t0, t1 = float(track[0]["t_vehicle_s"]), float(track[-1]["t_vehicle_s"])
    with open(run / "mock" / "setpoints.csv", newline="") as fh:
        up = np.array([float(r["u_up"]) for r in csv.DictReader(fh) if t0 <= float(r["t"]) <= t1])
    with open(run / "mock" / "state.csv", newline="") as fh:
        z = np.array([float(r["z"]) for r in csv.DictReader(fh) if t0 <= float(r["t"]) <= t1])
    assert len(up) > 300 and len(z) > 300
    return float(np.mean(np.abs(up) >= 0.95)), float(np.std(z))


@pytest.mark.parametrize("plant,autopilot", [("arducopter", "ardupilot"), ("px4", "px4")])
def test_the_circle_flies_no_vertical_limit_cycle(plant: str, autopilot: str,
                                                  tmp_path: Path) -> None:
    opts = {"plant": plant, "autopilot": autopilot}
    old = tmp_path / "r01.toml"
    old.write_text(CIRCLE.read_text() + "\n[controller]\nR = 0.1\n")
    before = fly_lockstep(old, tmp_path / "before", mock_options=opts)
    now = fly_lockstep(CIRCLE, tmp_path / "now", mock_options=opts)
    assert before.exit_code == 0 and now.exit_code == 0, (before.reason, now.reason)
    sat_before, z_before = _vertical(before.run_dir)
    sat_now, z_now = _vertical(now.run_dir)
    # the plant reproduces the limit cycle with the old weight (else this test proves nothing)
    assert sat_before > 0.2 and z_before > 0.03, (sat_before, z_before)
    assert sat_now < 0.02 and z_now < 0.02, (sat_now, z_now)
