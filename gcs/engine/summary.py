"""Run summary: the limit verdict of a flown mission and the summary.json fields the engine
adds to the record's metrics (:meth:`gcs.record.FlightRecord.write_summary`).

The verdict covers the whole flight when it was measured (:mod:`gcs.engine.measure`: every
state the vehicle reported and every setpoint sent, from arming to disarm, per phase):
``min_clearance_m`` is then the whole flight's, per obstacle, and entering an obstacle,
leaving the geofence, exceeding max_altitude or a setpoint above u_max in any phase is a
breach. Tracking figures (rmse, max error) stay the tracking steps'."""

from __future__ import annotations

from typing import Any

from controller.theorem import Theorem1Result
from gcs.autopilot import autopilot_for
from gcs.engine.measure import FlightFigures
from gcs.engine.state import landed_disarmed
from gcs.engine.types import PreflightReport, Result
from gcs.link import TelemetryState, VehicleLink
from gcs.mission import Mission
from gcs.plan import PlanReport
from gcs.record import FlightRecord
from gcs.safety import SafetyMonitor


def limit_breaches(
    mission: Mission, metrics: dict[str, Any], figures: FlightFigures | None = None
) -> str:
    """'; '-joined breaches of the mission's limits ('' if none): tracking error above
    ``safety.max_tracking_error`` beyond what the obstacles force (tracking steps); with the
    whole flight measured
    (``figures``), an obstacle's physical radius entered, the geofence left, max_altitude
    exceeded or a setpoint above u_max in any phase (from the tlog); otherwise setpoints above
    u_max and obstacles entered at the control steps (the record's ``metrics``)."""
    out = []
    max_err = metrics["max_err_m"]
    # the limit counts the error beyond what the obstacles force (gcs.safety.forced_deviation)
    beyond = metrics.get("max_err_unforced_m", max_err)
    if beyond is not None and beyond > mission.safety.max_tracking_error:
        extra = "" if beyond == max_err else f" ({beyond:.2f} m beyond what the obstacles force)"
        out.append(f"max tracking error {max_err:.2f} m{extra} > "
                   f"{mission.safety.max_tracking_error} m")
    if figures is not None and figures.measured:
        out.extend(figures.breaches())
        return "; ".join(out)
    if metrics["u_max_violations"]:
        out.append(f"{metrics['u_max_violations']} setpoints above u_max")
    names = [o.name for o in mission.obstacles]
    for name, c in zip(names, metrics["min_clearance_m"], strict=False):
        if c is not None and c < 0:
            out.append(f"obstacle {name} penetrated ({c:.2f} m)")
    return "; ".join(out)


def within_limits(
    mission: Mission, metrics: dict[str, Any], figures: FlightFigures | None = None
) -> bool:
    """No breach of the mission's limits (see :func:`limit_breaches`)."""
    return not limit_breaches(mission, metrics, figures)


def verdict(
    mission: Mission,
    result: str,
    reason: str,
    metrics: dict[str, Any],
    figures: FlightFigures | None = None,
) -> tuple[bool, str]:
    """(within limits, reason): a mission flown to the end that broke a limit keeps result
    'completed' but its reason names the breaches; an aborted or failed run's reason gets
    them appended."""
    breaches = limit_breaches(mission, metrics, figures)
    if result == Result.COMPLETED and breaches:
        reason = "mission flown, but outside its limits: " + breaches
    elif breaches:
        reason = f"{reason}; outside its limits: {breaches}"
    return not breaches, reason


def write_run_summary(
    record: FlightRecord,
    mission: Mission,
    safety: SafetyMonitor,
    st: TelemetryState,
    result: str,
    reason: str,
    preflight: PreflightReport | None,
    *,
    missed_periods: int,
    theorem_at_start: Theorem1Result | None,
    time_scale: float,
    setpoints_sent: int,
    changed_params: dict[str, float] | None = None,
    restored_params: dict[str, bool] | None = None,
    figures: FlightFigures | None = None,
    **extra: Any,
) -> tuple[dict[str, Any], bool, str]:
    """Write summary.json through ``record``: its metrics, the limit :func:`verdict`, how the
    vehicle ended (``st``), the safety counts, Theorem 1 (preflight and at the measured start
    state ``theorem_at_start``, None if not evaluated), the autopilot and its mode names, the
    parameters its preflight changed (``changed_params``: name -> old value) and whether each
    was set back (``restored_params``; absent: not yet), the whole-flight ``figures``.
    Returns (summary, within, reason)."""
    ap = autopilot_for(st.autopilot)
    metrics = record.metrics()
    whole: dict[str, Any] = {}
    if figures is not None:
        whole = figures.summary_fields()
        if figures.measured:
            metrics["min_clearance_m"] = figures.overall.min_clearance_by_obstacle_m
    within, reason = verdict(mission, result, reason, metrics, figures)
    summary = record.write_summary(
        result,
        reason,
        ended_landed_disarmed=landed_disarmed(st),
        safety_events=safety.counts_copy(),
        missed_periods=missed_periods,
        missed_deadlines=safety.missed_deadlines,
        theorem1_margin=None if preflight is None else preflight.theorem_margin,
        theorem1_satisfied=None if preflight is None else preflight.theorem_satisfied,
        theorem1_terms={} if preflight is None else preflight.theorem_terms,
        theorem1_margin_at_start=(
            None if theorem_at_start is None else float(theorem_at_start.margin)
        ),
        time_scale=time_scale,
        setpoints_sent=setpoints_sent,
        max_tracking_error_limit=float(mission.safety.max_tracking_error),
        within_limits=bool(within and result == Result.COMPLETED),
        autopilot=st.autopilot_name,
        autopilot_modes=(
            {}
            if ap is None
            else {"external": ap.external_name, "hold": ap.hold_name, "land": ap.land_name}
        ),
        autopilot_params={
            name: {"before": old, "restored": bool((restored_params or {}).get(name, False))}
            for name, old in (changed_params or {}).items()
        },
        **whole,
        **extra,
        **({"min_clearance_m": metrics["min_clearance_m"]} if figures is not None else {}),
    )
    return summary, within, reason


def link_fields(st: TelemetryState, link: VehicleLink | None) -> dict[str, Any]:
    """summary.json ``link``: what came in (invalid state messages refused, and why; messages
    received, less in lockstep the wall-timed frames no grant caused, counted apart as
    ``wall_timed_frames``; receive errors)."""
    wall_timed = int(getattr(link, "wall_timed_frames", 0) or 0)
    return {
        "telemetry_invalid": int(st.invalid_count),
        "telemetry_invalid_reason": st.invalid_reason,
        "messages_received": int(getattr(st, "messages", 0) or 0) - wall_timed,
        "wall_timed_frames": wall_timed,
        "receive_errors": int(getattr(link, "receive_errors", 0) or 0),
    }


def plan_fields(plan: PlanReport, strict: bool) -> dict[str, Any]:
    """summary.json ``plan``: refused (and why), the rerouted phases, warnings and errors."""
    return {
        "refused": plan.refused(strict),
        "reason": plan.reason(strict),
        "rerouted": [ph.phase for ph in plan.phases if ph.rerouted],
        "warnings": plan.warnings,
        "errors": plan.errors,
    }
