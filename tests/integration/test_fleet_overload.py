"""A fleet whose station cannot keep up stays safe: one vehicle's steps are made late (an
injected overload, ``run_fleet(step_delay_s=...)``: each of its steps first sleeps longer than
a control period), so it flies the fallback, which sees no neighbour term, through a crossing
whose references collide. The separation guard must keep every pair above the limit, judged
from the tlogs (each vehicle's LOCAL_POSITION_NED + home, on the tlogs' common wall clock),
and the record must say the station was overloaded.

On the wall clock at real time (a late step is a wall-clock matter: in lockstep the world
waits for every step), so this file is in WALLCLOCK_FILES."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from gcs.fleet import load_fleet
from gcs.fleet.run import run_fleet

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
#: b's injected step delay (wall s): over one 50 ms period, so every step of b is late
DELAY_S = 0.08


def _track(tlog: Path, sysid: int, home: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """(wall s of reception, shared ENU m) of every LOCAL_POSITION_NED in the tlog."""
    conn = mavutil.mavlink_connection(str(tlog))
    t, p = [], []
    while (m := conn.recv_match(type="LOCAL_POSITION_NED")) is not None:
        if m.get_srcSystem() == sysid:
            t.append(m._timestamp)
            p.append([m.y + home[0], m.x + home[1], -m.z + home[2]])  # NED -> ENU, + home
    conn.close()
    return np.array(t), np.array(p)


def test_a_vehicle_whose_steps_run_late_does_not_close_on_its_neighbour(tmp_path: Path) -> None:
    fleet = load_fleet(ROOT / "fleets" / "swap.toml")
    res = run_fleet(fleet, tmp_path / "run", step_delay_s={"b": DELAY_S})
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    a, b = fleet.vehicles
    (ta, pa), (tb, pb) = (
        _track(tmp_path / "run" / v.name / "telemetry.tlog", v.sysid, v.home.tolist())
        for v in (a, b)
    )
    assert len(ta) > 200 and len(tb) > 200
    keep = (ta >= tb[0]) & (ta <= tb[-1])
    pbi = np.stack([np.interp(ta[keep], tb, pb[:, i]) for i in range(3)], axis=1)
    closest = float(np.min(np.linalg.norm(pa[keep] - pbi, axis=1)))
    assert closest >= fleet.min_separation, (closest, summary["overload"])
    assert summary["breaches"] == []
    # the crossing was flown (a from x = -3 toward +3, b back): they went past each other,
    # a's x below b's at the start and above it at the end (with b late on every step, a
    # may still be yielding at the end: one run ended a at x = -1.56 m, b at -3.01 m)
    assert pa[0, 0] < pb[0, 0] and pa[-1, 0] > pb[-1, 0], (pa[0], pb[0], pa[-1], pb[-1])
    # the record says the station was overloaded, and by whom
    over = summary["overload"]
    assert over["overloaded"] is True
    assert over["late_share"]["b"] > 0.5, over
    assert over["episodes"]["b"] >= 1
    events = [json.loads(line) for line in
              (tmp_path / "run" / "b" / "events.jsonl").read_text().splitlines()]
    assert any(e["kind"] == "station_overloaded" for e in events)
    assert res.exit_code in (0, 1)  # b may fall behind its reference; safety is the point
