"""campaign.classify: one class per trial that did not succeed, the records first."""

from __future__ import annotations

import pytest

from campaign.classify import FailureClass, failure_class, failure_counts, record_figures


@pytest.mark.parametrize(("row", "cls"), [
    ({"success": 1}, None),
    ({"status": "ok", "u_max_violations": 0, "vehicle_u_max_excess": 2,
      "reason": "tracking error 2 m"}, FailureClass.U_MAX),
    ({"status": "ok", "min_clearance_m": -0.1, "reason": "mission flown, but outside its "
      "limits: obstacle pole-top penetrated"}, FailureClass.OBSTACLE),
    ({"status": "ok", "armed_obstacle_entries": 3, "reason": "mission flown"},
     FailureClass.OBSTACLE),
    ({"status": "timeout", "error": "no result"}, FailureClass.TIMEOUT),
    ({"status": "errored", "error": "invalid mission"}, FailureClass.ERRORED),
    ({"status": "ok", "reason": "preflight failed: battery: 5 %"}, FailureClass.PREFLIGHT),
    ({"status": "ok", "reason": "telemetry lost: the vehicle's failsafe took over"},
     FailureClass.LINK),
    ({"status": "ok", "reason": "vehicle left OFFBOARD (now AUTO.LOITER): its failsafe"},
     FailureClass.VEHICLE_FAILSAFE),
    ({"status": "ok", "reason": "tracking error 1.62 m > 1.5 m at t=5.80 s"},
     FailureClass.TRACKING),
    ({"status": "ok", "reason": "left the geofence at t=3.00 s"}, FailureClass.GEOFENCE),
    ({"status": "ok", "reason": "arm timed out after 30.0 s"}, FailureClass.COMMAND),
    ({"status": "ok", "reason": "something new"}, FailureClass.OTHER),
])
def test_each_rule(row: dict, cls: FailureClass | None) -> None:
    assert failure_class(row) == cls


def test_counts_and_record_figures() -> None:
    rows = [
        {"status": "ok", "success": 1, "min_clearance_m": 0.4, "u_max_violations": 0},
        {"status": "ok", "success": 0, "min_clearance_m": -0.05, "u_max_violations": 0,
         "reason": "obstacle penetrated"},
        {"status": "ok", "success": 0, "min_clearance_m": 0.3, "min_clearance_armed_m": 0.28,
         "vehicle_u_max_excess": 1, "armed_obstacle_entries": 0, "reason": "x",
         "record_problems": '["control.csv: 3 rows"]'},
        {"status": "errored", "success": 0, "error": "boom"},
    ]
    assert failure_counts(rows) == {FailureClass.OBSTACLE: 1, FailureClass.U_MAX: 1,
                                    FailureClass.ERRORED: 1}
    assert record_figures(rows) == {"flown": 3, "u_max_excess": 1, "obstacle_trials": 1,
                                    "min_clearance_m": -0.05, "min_clearance_armed_m": 0.28,
                                    "incomplete_records": 1}
