"""Run summary: the limit verdict of a flown mission and the summary.json fields the engine
adds to the record's metrics (:meth:`gcs.record.FlightRecord.write_summary`)."""

from __future__ import annotations

from typing import Any

from gcs.mission import Mission


def limit_breaches(mission: Mission, metrics: dict[str, Any]) -> str:
    """'; '-joined breaches of the mission's limits in the record's ``metrics`` ('' if none):
    setpoints above u_max, tracking error above ``safety.max_tracking_error``, an obstacle's
    physical radius entered (negative clearance)."""
    out = []
    if metrics["u_max_violations"]:
        out.append(f"{metrics['u_max_violations']} setpoints above u_max")
    max_err = metrics["max_err_m"]
    if max_err is not None and max_err > mission.safety.max_tracking_error:
        out.append(f"max tracking error {max_err:.2f} m > {mission.safety.max_tracking_error} m")
    names = [o.name for o in mission.obstacles]
    for name, c in zip(names, metrics["min_clearance_m"], strict=False):
        if c is not None and c < 0:
            out.append(f"obstacle {name} penetrated ({c:.2f} m)")
    return "; ".join(out)


def within_limits(mission: Mission, metrics: dict[str, Any]) -> bool:
    """No breach of the mission's limits (see :func:`limit_breaches`)."""
    return not limit_breaches(mission, metrics)


def verdict(
    mission: Mission, result: str, reason: str, metrics: dict[str, Any]
) -> tuple[bool, str]:
    """(within limits, reason): a mission flown to the end that broke a limit keeps result
    'completed' but its reason names the breaches."""
    within = within_limits(mission, metrics)
    if result == "completed" and not within:
        reason = "mission flown, but outside its limits: " + limit_breaches(mission, metrics)
    return within, reason
