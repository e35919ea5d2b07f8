"""Flown tracks from the records: every vehicle's LOCAL_POSITION_NED from its telemetry.tlog,
converted to ENU (``controller.frames``) and to the fleet's shared frame with its home, on the
tlog's common wall clock (all vehicles' tlogs are written by one station)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pymavlink import mavutil

from controller.frames import ned_to_enu
from gcs.fleet.schema import Fleet
from gcs.fleet.separation import pairwise_min


def tlog_track(path: str | Path, sysid: int, home: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t (n,) wall s, p (n, 3) shared ENU m) of system ``sysid``'s LOCAL_POSITION_NED in the
    tlog at ``path`` (ENU = frames.ned_to_enu(NED) + home); empty arrays if none."""
    ts: list[float] = []
    ps: list[np.ndarray] = []
    if not Path(path).exists():
        return np.zeros(0), np.zeros((0, 3))
    conn = mavutil.mavlink_connection(str(path), robust_parsing=True)
    try:
        while True:
            m = conn.recv_match(type="LOCAL_POSITION_NED")
            if m is None:
                break
            if m.get_srcSystem() != sysid:
                continue
            ts.append(float(m._timestamp))
            ps.append(ned_to_enu(np.array([m.x, m.y, m.z], dtype=float)))
    finally:
        conn.close()
    if not ts:
        return np.zeros(0), np.zeros((0, 3))
    return np.asarray(ts), np.vstack(ps) + np.asarray(home, dtype=float)[None, :]


def fleet_tracks(fleet: Fleet, run_dir: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every vehicle's track from ``run_dir/<name>/telemetry.tlog``, shared frame."""
    run_dir = Path(run_dir)
    return {
        v.name: tlog_track(run_dir / v.name / "telemetry.tlog", v.sysid, v.home)
        for v in fleet.vehicles
    }


def tlog_separation(fleet: Fleet, run_dir: str | Path) -> dict[str, tuple[float, float]]:
    """Minimum pairwise separation (m) over the whole recorded flight and when (wall s), from
    the tlogs: ``{"a-b": (min m, t)}``."""
    return pairwise_min(fleet_tracks(fleet, run_dir))
