"""Snapshot test of the fleet's terminal station (``gcs fly FLEET``, pytest-textual-snapshot):
the rows, the status line, the shared top view and the event log, connected, both vehicles
airborne and tracking.

As in ``test_tui_snapshots.py``: a fixed terminal size, no process, no vehicle and no clock.
:class:`ScriptedFlight` stands in for :class:`gcs.fleet.flight.FleetFlight`: its commands
return at once and report through the app's event callback as the vehicles' sessions do, and
its snapshots are a made-up flight along the fleet's references at the time the test sets; the
app's poll timer is slowed so that only the test polls. Update after a deliberate change with
``pytest tests/gcs/test_fleet_tui_snapshots.py --snapshot-update`` (docs/tui.md).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import pytest_textual_snapshot

from gcs.engine.types import LinkStatus, Phase, SessionEvent, SessionSnapshot
from gcs.events import EventKind
from gcs.fleet import load_fleet
from gcs.fleet.board import Horizon
from gcs.fleet.schema import Fleet
from gcs.fleet.tui import FleetApp

# see test_tui_snapshots.py: stored as .svg under syrupy 7
pytest_textual_snapshot.SVGImageExtension.file_extension = "svg"

SIZE = (140, 44)

SWAP = """\
name = "swap"
description = "a straight east, b an S-curve west, both through (0, 0, 1.5) at t = 7.23 s."

[fleet]
min_separation = 1.0
safety_radius = 1.5
neighbour_lambda = 300.0
on_separation_loss = "hold_all"

[[vehicles]]
name = "a"
connection = "mock"
home = [-3.0, 0.0, 0.0]
[vehicles.trajectory]
type = "line"
start = [-3.0, 0.0, 1.5]
end = [3.0, 0.0, 1.5]
duration = 14.4688
yaw = { mode = "fixed", yaw_deg = 0.0 }
[vehicles.plan]
hold_s = 1.0

[[vehicles]]
name = "b"
connection = "mock"
home = [3.0, 0.0, 0.0]
[vehicles.trajectory]
type = "waypoints"
points = [[3.0, 0.0, 1.5], [1.5, 1.0, 1.5], [0.0, 0.0, 1.5], [-1.5, -1.0, 1.5], [-3.0, 0.0, 1.5]]
max_speed = 0.8
yaw = { mode = "fixed", yaw_deg = 180.0 }
[vehicles.plan]
hold_s = 1.0
"""


class _Board:
    def __init__(self, flight: ScriptedFlight) -> None:
        self.flight = flight

    def horizon(self, name: str) -> Horizon | None:
        """One second ahead on the reference (shared frame), once tracking."""
        if self.flight.t is None:
            return None
        v = self.flight.fleet.vehicle(name)
        taus = self.flight.t + np.linspace(0.0, 1.0, 21)
        return Horizon(self.flight.t, 0.05, v.reference_positions(taus))


class _Monitor:
    breaches: list[Any] = []


class ScriptedFlight:
    """What the fleet app uses of a :class:`gcs.fleet.flight.FleetFlight`, scripted: every
    command returns at once; ``t`` (s of tracking, None before the missions start) sets where
    the vehicles are."""

    def __init__(self, fleet: Fleet, run_dir: Path, *, time_scale: float,
                 mock_options: Any, on_event: Callable[[str, SessionEvent], None]) -> None:
        self.fleet = fleet
        self.on_event = on_event
        self.opened = False
        self.airborne: set[str] = set()
        self.t: float | None = None
        self.board = _Board(self)
        self.monitor = _Monitor()
        self.commands = 0  # commands carried out

    def names(self, names: Iterable[str] | None) -> list[str]:
        return list(names) if names is not None else [v.name for v in self.fleet.vehicles]

    def _say(self, name: str, t: float, kind: EventKind, message: str) -> None:
        self.on_event(name, SessionEvent(kind, message, t_vehicle_s=t))

    def open(self) -> None:
        for i, v in enumerate(self.fleet.vehicles):
            self._say(v.name, 1.0 + i, EventKind.CONNECTED,
                      f"connected to PX4 vehicle {v.sysid}/1, mode AUTO.LOITER, disarmed")
        self.opened = True
        self.commands += 1

    def takeoff(self, names: Iterable[str] | None = None) -> None:
        for i, name in enumerate(self.names(names)):
            self._say(name, 10.0 + 8 * i, EventKind.ARMED, "armed")
            self._say(name, 17.0 + 8 * i, EventKind.TAKEOFF, "take-off complete at 1.50 m")
            self.airborne.add(name)
        self.commands += 1

    def start_missions(self, names: Iterable[str] | None = None) -> None:
        self.t = 0.0
        self.commands += 1

    def pause(self, names: Iterable[str] | None = None) -> None: ...
    def resume(self, names: Iterable[str] | None = None) -> None: ...
    def land(self, names: Iterable[str] | None = None) -> None: ...
    def abort(self, reason: str = "") -> None: ...
    def wait_landed(self) -> None: ...
    def close(self) -> None: ...

    def position_of(self, name: str) -> np.ndarray | None:
        """On the reference, 8 cm to the north of it (shared frame), once connected."""
        if not self.opened:
            return None
        v = self.fleet.vehicle(name)
        if name not in self.airborne:
            return np.asarray(v.home, float)
        t = 0.0 if self.t is None else self.t
        return v.reference_positions(np.array([t]))[0] + np.array([0.0, 0.08, 0.0])

    def snapshots(self) -> dict[str, SessionSnapshot]:
        if not self.opened:
            return {}
        return {v.name: self._snapshot(v.name, i) for i, v in enumerate(self.fleet.vehicles)}

    def _snapshot(self, name: str, i: int) -> SessionSnapshot:
        home = np.asarray(self.fleet.vehicle(name).home, float)
        p = self.position_of(name)
        tracking = self.t is not None
        return SessionSnapshot(
            phase=Phase.TRACKING if tracking else (Phase.READY if name in self.airborne
                                                    else Phase.PREFLIGHT_OK),
            link_status=LinkStatus.CONNECTED, heartbeat_age_s=0.1, autopilot="PX4",
            mode="OFFBOARD" if tracking else "AUTO.LOITER", armed=name in self.airborne,
            landed_state="IN_AIR" if name in self.airborne else "ON_GROUND",
            battery_voltage_v=12.4, battery_remaining_pct=90,
            position_enu=None if p is None else (p - home).tolist(), velocity_body=None,
            yaw_rad=0.0, yaw_rate_rad_s=0.0, vehicle_time_s=30.0 + (self.t or 0.0),
            progress=0.0, elapsed_s=self.t or 0.0, remaining_s=0.0, last_step=None,
            last_u_sent=None, solve_ms_median=1.9 + 0.4 * i if tracking else None,
            solve_ms_p99=None, fallbacks=0, V=None, margin=None, safety_counts={},
            missed_periods=0, steps=0, setpoints_sent=0, run_dir=None, result=None, reason="",
        )

    def separations(self) -> dict[str, float | None]:
        a, b = (self.position_of(v.name) for v in self.fleet.vehicles)
        return {"a-b": None if a is None or b is None else float(np.linalg.norm(a - b))}


async def until(pilot: Any, cond: Callable[[], bool], what: str, tries: int = 500) -> None:
    for _ in range(tries):
        if cond():
            return
        await pilot.pause()
    raise AssertionError(f"never happened: {what}")


@pytest.fixture
def fleet(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Fleet:
    monkeypatch.chdir(tmp_path)
    Path("swap.toml").write_text(SWAP)
    return load_fleet(Path("swap.toml"))


def test_fleet_station_tracking(snap_compare, fleet: Fleet) -> None:
    app = FleetApp(fleet, Path("run"), flight_factory=ScriptedFlight)
    app.POLL_HZ = 1e-3  # one poll in 1000 s: only the test polls

    async def run_before(pilot: Any) -> None:
        flight = app.flight
        for key, done in (("c", 1), ("t", 2), ("s", 3)):
            await pilot.press(key)
            await until(pilot, lambda done=done: flight.commands == done and not app._busy,
                        f"command {key}")
            await pilot.pause()
        for k in range(13):  # 0 .. 6 s of tracking, one poll per 0.5 s
            flight.t = 0.5 * k
            app._poll()
        await pilot.pause()

    assert snap_compare(app, terminal_size=SIZE, run_before=run_before)
