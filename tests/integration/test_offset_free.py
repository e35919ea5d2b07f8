"""Offset-free tracking in flight: `gcs run` against the real sitl-mock under a steady wind.

The wind is the mock's (``--mock-option wind=...``, integrated by its plant), unknown to the
station; the checks compare the station's record of where the vehicle was against the
reference (control.csv) and its wind estimate against the wind the mock was given.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs.record import read_control_csv

ROOT = Path(__file__).resolve().parents[2]
CIRCLE = ROOT / "missions" / "circle.toml"
SPEED = float(os.environ.get("GCS_TEST_SPEED", "4"))
WIND = (0.5, 0.3, 0.0)

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"]
                                     if env.get("PYTHONPATH") else "")
    return env


def _run(mission: Path, out: Path, *mock: str) -> subprocess.Popen:
    args = [sys.executable, "-m", "gcs.cli", "run", str(mission), "--headless", "--quiet",
            "--lockstep", "--out", str(out)]
    for m in mock:
        args += ["--mock-option", m]
    return subprocess.Popen(args, cwd=ROOT, env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _circle(tmp: Path, estimate: bool) -> Path:
    """The bundled circle with u_max 1.5 m/s: on its upwind leg the 0.63 m/s circle needs
    |v - w| = 1.21 m/s of air speed, beyond the bundled 1 m/s (there no model helps; the
    table in docs/identify.md shows that case)."""
    text = CIRCLE.read_text().replace("u_max = 1.0", "u_max = 1.5").replace(
        "[plan]", f"[controller]\ndisturbance_estimate = {str(estimate).lower()}\n\n[plan]")
    path = tmp / f"circle_{'on' if estimate else 'off'}.toml"
    path.write_text(text)
    return path


def test_circle_in_steady_wind_loses_more_than_half_its_error_with_the_estimate(
    tmp_path: Path,
) -> None:
    w = ",".join(f"{v:g}" for v in WIND)
    procs = {est: _run(_circle(tmp_path, est), tmp_path / f"run_{est}", f"wind={w}")
             for est in (False, True)}
    for est, p in procs.items():
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, (est, out[-2000:], err[-2000:])
    rms: dict[bool, float] = {}
    for est in (False, True):
        run = tmp_path / f"run_{est}"
        summary = json.loads((run / "summary.json").read_text())
        assert summary["result"] == "completed" and summary["u_max_violations"] == 0
        c = read_control_csv(run / "control.csv")
        late = c["t_ref_s"] >= 5.0  # after the start transient and the observer's 3 T
        rms[est] = float(np.sqrt(np.mean(c["pos_err_m"][late] ** 2)))
        west = np.column_stack([c[f"wind_est_{a}"] for a in "xyz"])
        if est:
            # the estimate is the mock's wind (ENU m/s) once settled (median: a CPU-starved
            # period on this shared machine may shake it for a moment)
            err = np.abs(np.median(west[late], axis=0) - np.asarray(WIND))
            assert np.all(err < 0.05), err
        else:
            assert np.all(np.isnan(west))
    assert rms[True] < 0.5 * rms[False], rms
