"""The station's pytest plugin as a user meets it: the example test file of docs/examples,
run by pytest in a fresh process, finds its fixtures through the installed entry point."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "docs" / "examples" / "test_my_mission.py"

pytestmark = [pytest.mark.integration]


def _pytest(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--rootdir", str(cwd),
         *args], cwd=cwd, capture_output=True, text=True, timeout=300,
    )


def test_the_example_file_runs_as_a_users_test(tmp_path):
    target = tmp_path / "test_my_mission.py"
    target.write_text(EXAMPLE.read_text().replace(
        'Path(__file__).resolve().parents[2] / "missions"', f'Path({str(ROOT / "missions")!r})'))
    proc = _pytest(str(target), cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "2 passed" in proc.stdout


def test_a_failing_bound_fails_the_users_test(tmp_path):
    target = tmp_path / "test_tight.py"
    target.write_text(
        "def test_hover_too_tight(lockstep_flight):\n"
        f"    flight = lockstep_flight({str(ROOT / 'missions' / 'hover.toml')!r})\n"
        "    assert flight.exit_code == 0\n"
        "    assert flight.summary['rmse_m'] < 1e-9\n"
    )
    proc = _pytest(str(target), cwd=tmp_path)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "1 failed" in proc.stdout and "rmse_m" in proc.stdout
