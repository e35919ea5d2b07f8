"""Fleet files for the fleet TUI tests (helpers only)."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def swap_with_patient_vehicles(tmp: Path) -> Path:
    """fleets/swap.toml with each bundled mock's PX4 COM_OF_LOSS_T at 2.5 s (its own
    ``mock_options``). These tests are about the fleet station's screens and web view, flown at
    ``--speed 2`` in the test's own process beside Textual: there the default 1 s is 0.5 s of
    wall time, and a busy CI core can hold the station's stream that long during a take-off.
    The offboard-loss timer itself is tested elsewhere (test_station_stall.py, the kill tests)."""
    text = (ROOT / "fleets" / "swap.toml").read_text(encoding="utf-8")
    line = 'connection = "mock"'
    assert text.count(line) == 2
    text = text.replace(line, line + '\nmock_options = ["param=COM_OF_LOSS_T=2.5"]')
    path = tmp / "swap.toml"
    path.write_text(text, encoding="utf-8")
    return path
