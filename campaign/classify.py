"""Every campaign trial that did not succeed, put in one class; and the safety figures of a
campaign computed from its records.

:func:`failure_class` looks at what the records measured first (a setpoint above u_max, a
true-state sample inside an obstacle: the sim's plant trajectory, or the mock's own log for a
lockstep mock trial), then at the status, then at the reason the station or the offline loop
gave; a reason no rule knows is :attr:`FailureClass.OTHER`, so the report lists it for a rule to
be written. :func:`record_figures` sums what the records say over a table's rows.
"""

from __future__ import annotations

from collections import Counter
from enum import StrEnum
from typing import Any


class FailureClass(StrEnum):
    """Why a trial did not succeed (one per trial, the first rule that holds, in this order)."""

    U_MAX = "a setpoint above u_max"
    OBSTACLE = "inside an obstacle"
    ERRORED = "errored (crashed, invalid mission, dead worker)"
    TIMEOUT = "timed out"
    PREFLIGHT = "refused before arming (preflight)"
    LINK = "telemetry or link lost"
    VEHICLE_FAILSAFE = "the vehicle's own failsafe took over"
    TRACKING = "tracking error over the limit"
    GEOFENCE = "left the geofence"
    ALTITUDE = "above max_altitude"
    DIVERGED = "the closed loop diverged"
    COMMAND = "a command timed out or was refused"
    OTHER = "other (no rule yet)"


#: (class, words in the reason) for the reason-based rules, in order
_REASON_RULES: tuple[tuple[FailureClass, tuple[str, ...]], ...] = (
    (FailureClass.PREFLIGHT, ("preflight failed",)),
    (FailureClass.LINK, ("telemetry lost", "link lost", "no reply", "no telemetry")),
    (FailureClass.VEHICLE_FAILSAFE, ("left offboard", "left guided", "failsafe")),
    (FailureClass.TRACKING, ("tracking error",)),
    (FailureClass.GEOFENCE, ("geofence",)),
    (FailureClass.ALTITUDE, ("max_altitude",)),
    (FailureClass.DIVERGED, ("diverge", "non-finite", "nan")),
    (FailureClass.COMMAND, ("timed out", "not confirmed", "denied", "refused")),
)


def _n(row: dict[str, Any], key: str) -> float:
    v = row.get(key)
    return float(v) if v is not None else 0.0


def failure_class(row: dict[str, Any]) -> FailureClass | None:
    """The class of a table row that did not succeed (None for a successful one)."""
    if row.get("success"):
        return None
    if _n(row, "u_max_violations") > 0 or _n(row, "vehicle_u_max_excess") > 0:
        return FailureClass.U_MAX
    clear = row.get("min_clearance_m")
    if _n(row, "armed_obstacle_entries") > 0 or (clear is not None and clear < 0):
        return FailureClass.OBSTACLE
    if row.get("status") == "timeout":
        return FailureClass.TIMEOUT
    if row.get("status") != "ok":
        return FailureClass.ERRORED
    reason = str(row.get("reason") or "").lower()
    for cls, words in _REASON_RULES:
        if any(w in reason for w in words):
            return cls
    return FailureClass.OTHER


def failure_counts(rows: list[dict[str, Any]]) -> Counter[FailureClass]:
    """How many rows fall in each class (successful rows are not counted)."""
    return Counter(c for c in map(failure_class, rows) if c is not None)


def record_figures(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """What the records of the flown rows say: ``u_max_excess`` (sim: plant inputs above
    u_max; lockstep mock: setpoints the vehicle accepted above it), ``obstacle_trials`` (rows
    with a true-state sample inside an obstacle: sim ``min_clearance_m`` < 0, mock
    ``armed_obstacle_entries`` > 0), ``min_clearance_m`` (least over the rows),
    ``incomplete_records`` (lockstep mock rows whose run directory was not complete)."""
    flown = [r for r in rows if r.get("status") == "ok"]
    clear = [float(r["min_clearance_m"]) for r in flown if r.get("min_clearance_m") is not None]
    armed = [float(r["min_clearance_armed_m"]) for r in flown
             if r.get("min_clearance_armed_m") is not None]
    return {
        "flown": len(flown),
        "u_max_excess": int(sum(_n(r, "u_max_violations") + _n(r, "vehicle_u_max_excess")
                                for r in flown)),
        "obstacle_trials": sum(1 for r in flown if _n(r, "armed_obstacle_entries") > 0 or (
            r.get("min_clearance_m") is not None and float(r["min_clearance_m"]) < 0)),
        "min_clearance_m": min(clear) if clear else None,
        "min_clearance_armed_m": min(armed) if armed else None,
        "incomplete_records": sum(1 for r in flown if r.get("record_problems")),
    }
