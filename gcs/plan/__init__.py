"""Whole-flight planning before arming: clearance of every phase and feasibility of the reference.

* ``gcs.plan.flight``: the flight as segments (take-off column, transit, reference, hold,
  landing column; aborts), each checked against every obstacle's physical radius plus
  ``[plan] clearance_margin`` and the geofence/ceiling; clear alternatives where blocked.
  ``gcs.plan.segments``: the segment, hit and finding types and the checks;
  ``gcs.plan.abort``: the landing from points of the flight after an abort.
* ``gcs.plan.route``: clear routes around obstacles and free landing spots (pure geometry).
* ``gcs.plan.feasibility``: the reference's demands (body speeds, yaw rate, zero-error input)
  against the vehicle's limits.
* ``gcs.plan.report``: :func:`plan_report` ``(mission) -> PlanReport`` for ``gcs check`` and
  the engine's preflight.
"""

from gcs.plan.feasibility import REFUSE_FACTOR, Demand, Feasibility, reference_feasibility
from gcs.plan.flight import landing_route, plan_flight
from gcs.plan.report import PlanReport, plan_report
from gcs.plan.route import Airspace, LandingRoute, clear_route, find_landing
from gcs.plan.segments import Finding, Hit, PhaseResult, Segment

__all__ = [
    "REFUSE_FACTOR",
    "Airspace",
    "Demand",
    "Feasibility",
    "Finding",
    "Hit",
    "LandingRoute",
    "PhaseResult",
    "PlanReport",
    "Segment",
    "clear_route",
    "find_landing",
    "landing_route",
    "plan_flight",
    "plan_report",
    "reference_feasibility",
]
