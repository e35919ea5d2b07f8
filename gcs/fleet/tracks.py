"""Flown tracks from the records: every vehicle's LOCAL_POSITION_NED from its telemetry.tlog,
converted to ENU (``controller.frames``) and to the fleet's shared frame with its home, on the
tlog's common wall clock (all vehicles' tlogs are written by one station), or in lockstep on
the vehicles' own clock (one fleet clock for all: the tlog holds the station's grants)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.frames import ned_to_enu
from gcs.fleet.schema import Fleet
from gcs.fleet.separation import pairwise_min
from gcs.link.wire import mavutil  # MAVLink 2 and the common dialect, set up once for the station


def tlog_track(path: str | Path, sysid: int, home: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t (n,) s, p (n, 3) shared ENU m) of system ``sysid``'s LOCAL_POSITION_NED in the tlog
    at ``path`` (ENU = frames.ned_to_enu(NED) + home); empty arrays if none. t is the wall
    stamp, or in a lockstep flight (grants in the tlog) the vehicle's time_boot_ms."""
    wall: list[float] = []
    boot: list[float] = []
    ps: list[np.ndarray] = []
    lockstep = False
    if not Path(path).exists():
        return np.zeros(0), np.zeros((0, 3))
    conn = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
    try:
        while True:
            m = conn.recv_match(type=["LOCAL_POSITION_NED", "NAMED_VALUE_INT"])
            if m is None:
                break
            if m.get_type() == "NAMED_VALUE_INT":
                lockstep = lockstep or (m.get_srcSystem() != sysid and str(m.name).rstrip(
                    "\x00") in ("LOCKSTEP", "LOCKSTEP_P"))
                continue
            if m.get_srcSystem() != sysid:
                continue
            wall.append(float(m._timestamp))
            boot.append(m.time_boot_ms / 1000.0)
            ps.append(ned_to_enu(np.array([m.x, m.y, m.z], dtype=float)))
    finally:
        conn.close()
    if not ps:
        return np.zeros(0), np.zeros((0, 3))
    t = np.asarray(boot if lockstep else wall)
    return t, np.vstack(ps) + np.asarray(home, dtype=float)[None, :]


def fleet_tracks(fleet: Fleet, run_dir: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every vehicle's track from ``run_dir/<name>/telemetry.tlog``, shared frame."""
    run_dir = Path(run_dir)
    return {
        v.name: tlog_track(run_dir / v.name / "telemetry.tlog", v.sysid, v.home)
        for v in fleet.vehicles
    }


def tlog_separation(fleet: Fleet, run_dir: str | Path) -> dict[str, tuple[float, float]]:
    """Minimum pairwise separation (m) over the whole recorded flight and when (wall s, in
    lockstep fleet s), from the tlogs: ``{"a-b": (min m, t)}``."""
    return pairwise_min(fleet_tracks(fleet, run_dir))
