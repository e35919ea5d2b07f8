"""`gcs fly FLEET` (Textual) driven by Textual's Pilot against real bundled sitl-mock
processes (the swap fleet, --speed 2): one row per vehicle, connect + preflight, take off
(one after another), start both missions together, then ABORT with one key and no
confirmation: every vehicle holds and lands; quit. Every wait has a timeout."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from fleet_files import swap_with_patient_vehicles
from textual.widgets import DataTable

from gcs.fleet import load_fleet
from gcs.fleet.tui import FleetApp, FleetTopView

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]


async def _until(pilot, cond: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        await pilot.pause(0.2)
    raise AssertionError(f"timed out ({timeout} s) waiting for {what}")


def test_fleet_tui_flies_and_aborts_all(tmp_path: Path) -> None:
    fleet = load_fleet(swap_with_patient_vehicles(tmp_path))
    app = FleetApp(fleet, tmp_path / "run", time_scale=2.0)

    async def scenario() -> None:
        async with app.run_test(size=(140, 44)) as pilot:
            table = app.query_one("#rows", DataTable)
            assert table.row_count == 2
            assert app.query_one("#top", FleetTopView) is not None
            await pilot.press("c")
            await _until(pilot, lambda: len(app.flight.reports) == 2 and not app._busy, 120,
                         "connect + preflight")
            assert all(r.ok for r in app.flight.reports.values())
            assert table.get_cell_at((0, 2)) == "connected"
            await pilot.press("t")
            await _until(pilot, lambda: app.flight.airborne == {"a", "b"} and not app._busy,
                         120, "both take-offs")
            snaps = app.flight.snapshots()
            assert all(s.armed and s.position_enu[2] > 1.2 for s in snaps.values())
            await pilot.press("s")
            await _until(pilot, lambda: all(s.elapsed_s > 1.0
                                            for s in app.flight.snapshots().values()),
                         60, "both missions tracking")
            await pilot.press("x")  # no confirmation
            await _until(pilot, lambda: not any(s.armed for s in app.flight.snapshots().values()),
                         120, "every vehicle landed and disarmed")
            events = (tmp_path / "run" / "a" / "events.jsonl").read_text()
            assert "operator abort (fleet)" in events
            assert "operator abort (fleet)" in (tmp_path / "run" / "b" / "events.jsonl").read_text()
            await pilot.press("q")
            await _until(pilot, lambda: not app.is_running, 30, "quit")

    asyncio.run(scenario())
