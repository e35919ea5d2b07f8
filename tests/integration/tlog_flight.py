"""Read a flight back from a ground station's telemetry.tlog (test helper): the vehicle's own
LOCAL_POSITION_NED between its arming and its disarming, judged only by what the vehicle sent
(its HEARTBEAT armed flag, its positions), never by the station's summary.

Positions are converted NED -> ENU here by hand (x_enu = y_ned, y_enu = x_ned, z_enu =
-z_ned), independently of ``controller.frames``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

ARMED = mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
GCS_SYSID = 255


@dataclass
class ArmedFlight:
    """The vehicle's reported positions while it reported itself armed: ``t`` (vehicle s),
    ``wall`` (tlog s), ``p`` ((n, 3) ENU m); ``arm_wall``/``disarm_wall`` (None: never /
    still armed at the end); ``armed_ever``."""

    t: np.ndarray
    wall: np.ndarray
    p: np.ndarray
    arm_wall: float | None
    disarm_wall: float | None
    station_arm_commands: int

    @property
    def armed_ever(self) -> bool:
        return self.arm_wall is not None


def tlog_messages(tlog: Path) -> Iterator[Any]:
    """Every message of ``tlog`` in order (common dialect), up to a torn last record; the
    file is closed when the iteration ends."""
    log = mavutil.mavlink_connection(str(tlog), dialect="common")
    try:
        while True:
            try:
                m = log.recv_match()
            except Exception:  # a torn last record
                return
            if m is None:
                return
            yield m
    finally:
        log.close()


def armed_flight(tlog: Path) -> ArmedFlight:
    """Every finite LOCAL_POSITION_NED of the vehicle (sysid != 255) received while its last
    HEARTBEAT said armed."""
    armed = False
    arm_wall = disarm_wall = None
    ts, walls, ps = [], [], []
    arm_cmds = 0
    for m in tlog_messages(tlog):
        kind = m.get_type()
        src = m.get_srcSystem()
        if kind == "COMMAND_LONG" and src == GCS_SYSID:
            if m.command == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM and m.param1 == 1:
                arm_cmds += 1
            continue
        if src == GCS_SYSID:
            continue
        if kind == "HEARTBEAT" and m.type != mavutil.mavlink.MAV_TYPE_GCS:
            now = bool(m.base_mode & ARMED)
            if now and not armed and arm_wall is None:
                arm_wall = m._timestamp
            if armed and not now:
                disarm_wall = m._timestamp
            armed = now
        elif kind == "LOCAL_POSITION_NED" and armed:
            v = (m.x, m.y, m.z)
            if all(math.isfinite(c) and abs(c) < 1e5 for c in v):
                ts.append(m.time_boot_ms / 1000.0)
                walls.append(m._timestamp)
                ps.append((m.y, m.x, -m.z))
    return ArmedFlight(
        np.asarray(ts), np.asarray(walls), np.asarray(ps).reshape(-1, 3), arm_wall,
        disarm_wall, arm_cmds,
    )


def sphere_or_cylinder_clearance(p: np.ndarray, ob) -> np.ndarray:  # noqa: ANN001
    """Distance (m) from each row of ``p`` to the physical surface of ``ob`` (negative
    inside), computed here from the obstacle's centre, radius and kind."""
    c = np.asarray(ob.center, dtype=float)
    kind = getattr(ob, "kind", None) or getattr(ob, "shape", None) or "sphere"
    if str(kind).startswith("cyl"):
        d = np.hypot(p[:, 0] - c[0], p[:, 1] - c[1])
    else:
        d = np.linalg.norm(p - c, axis=1)
    return d - float(ob.radius)


def fence_margin(p: np.ndarray, fence) -> np.ndarray:  # noqa: ANN001
    """Horizontal distance (m) from each row of ``p`` to the boundary of ``fence``, positive
    on its allowed side (inside an inclusion, outside an exclusion), computed here: the
    inside test by matplotlib's Path, the distance edge by edge."""
    from matplotlib.path import Path as MplPath

    xy = np.asarray(p, dtype=float)[:, :2]
    if fence.polygon is None:
        inside = np.hypot(*(xy - np.asarray(fence.center)).T) - float(fence.radius)
        d, is_in = np.abs(inside), inside < 0
    else:
        poly = np.asarray(fence.polygon, dtype=float)
        is_in = MplPath(poly).contains_points(xy)
        d = np.full(len(xy), np.inf)
        for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
            ab = b - a
            t = np.clip(((xy - a) @ ab) / float(ab @ ab), 0.0, 1.0)
            d = np.minimum(d, np.linalg.norm(xy - (a + t[:, None] * ab), axis=1))
    signed = np.where(is_in, d, -d)
    return signed if str(fence.kind) == "inclusion" else -signed
