"""The geofence-height and tracking-error rules of the safety monitor (:mod:`gcs.safety`, whose
docstring states them), shared with the whole-flight measurement (:mod:`gcs.engine.measure`)
and the flight record. Pure. Frames: ENU m; landed states are MAV_LANDED_STATE values.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: Largest ground reference (m, |ENU z| of the estimate at arming) taken as the ground; a
#: larger offset is clipped to it (an estimate that far off is not a ground to fly from).
GROUND_REF_MAX_M = 1.0
#: MAV_LANDED_STATE values in which the geofence floor is not a breach: ON_GROUND, LANDING.
FLOOR_EXEMPT_LANDED_STATES = (1, 4)

def ground_reference(z_enu: float) -> float:
    """The ground height (ENU m) the heights are measured from, for an estimate at
    ``z_enu`` (m, ENU) at arming: ``z_enu`` clipped to +-:data:`GROUND_REF_MAX_M`; 0 if not
    finite."""
    z = float(z_enu)
    return float(np.clip(z, -GROUND_REF_MAX_M, GROUND_REF_MAX_M)) if np.isfinite(z) else 0.0


def fence_out(p: np.ndarray, lo: np.ndarray, hi: np.ndarray, ground_z: float = 0.0,
              landed_state: int | None = None) -> bool:
    """True when position ``p`` (3,) ENU m is outside the box ``lo``..``hi`` (ENU m) with the
    heights measured from ``ground_z`` (ENU m, :func:`ground_reference`): x, y against the
    box, ``p[2] - ground_z`` against its floor and ceiling; the floor is not checked in the
    landed states :data:`FLOOR_EXEMPT_LANDED_STATES` (MAV_LANDED_STATE; None: unknown)."""
    p = np.asarray(p, dtype=float)
    h = float(p[2]) - float(ground_z)
    if np.any(p[0:2] < lo[0:2]) or np.any(p[0:2] > hi[0:2]) or h > hi[2]:
        return True
    return h < lo[2] and landed_state not in FLOOR_EXEMPT_LANDED_STATES


def forced_deviation(ref_p: np.ndarray, obstacles: tuple[Any, ...] | list[Any]) -> float:
    """The tracking error (m) the obstacles force at reference position ``ref_p`` (3,) ENU m:
    the deepest intrusion ``r_s - distance(ref_p, centre)`` of the reference into an
    obstacle's safety radius (``controller.obstacles.Obstacle``: centre, axis for a cylinder),
    0 outside them all. A lower bound where safety regions overlap."""
    depth = 0.0
    for ob in obstacles:
        depth = max(depth, float(ob.safety_radius) - float(ob.distance_to_center(ref_p)))
    return depth
