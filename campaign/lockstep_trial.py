"""A mock-mode trial in lockstep, flown in the worker's own process: the bundled
``sitl-mock --lockstep`` as a real process on free loopback ports, the station
(:func:`gcs.engine.run_mission`, what ``gcs run --headless --lockstep`` runs) in the worker, so
the station's start-up (imports, the solver's first build) is paid once per worker instead of
once per trial. The flight is a function of the mission variant, the factors and the seed, so
the row's ``command`` (``gcs run ... --lockstep``) flies the same flight as a process of its
own (checked by ``tests/campaign/test_lockstep_inprocess.py``).

The row is the one :func:`campaign.trial.run_mock_trial` returns (the summary's keys,
``exit_code`` as ``gcs run`` would return it, ``min_clearance_flight_m``), plus what the
vehicle's own log says, computed from it and not from the station's summary
(:func:`gcs.record_audit.audit_vehicle_log`): ``vehicle_u_max_excess`` (setpoints the vehicle
accepted above u_max), ``armed_obstacle_entries`` (true-state samples inside an obstacle from
arming to disarming) and ``min_clearance_armed_m``; and ``record_problems`` (the run directory's
completeness, :func:`gcs.record_audit.check_record`; None when complete). A mission whose plan
is refused is "errored", as ``gcs run``'s exit 2 is; the mock is started with ``--duration``
``timeout_s``, so it exits by itself should the worker be killed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from campaign.trial import (
    SUMMARY_KEYS,
    TrialStatus,
    TrialTask,
    _ensure_mission_file,
    _flight_clearance,
    mock_options,
)
from gcs.bundled_mock import bundled_mock
from gcs.bundled_mock import mock_options as checked_options
from gcs.engine import run_mission
from gcs.mission import MissionError, parse_mission
from gcs.plan import plan_report
from gcs.record_audit import audit_vehicle_log, check_record


def run_lockstep_trial(task: TrialTask) -> dict[str, Any]:
    """Fly ``task`` (mock mode, lockstep) in this process; its row (see the module
    docstring). An invalid mission, a refused plan or a bad mock option is an "errored" row."""
    mission_file = _ensure_mission_file(task)
    try:
        mission = parse_mission(task.mission_text, task.mission_file)
        opts = checked_options(mock_options(task.params, task.seed))
    except (MissionError, ValueError) as exc:
        return {"status": TrialStatus.ERRORED, "error": f"invalid mission: {exc}"}
    plan = plan_report(mission)
    if plan.refused(False):
        return {"status": TrialStatus.ERRORED,
                "error": f"mission refused: {plan.reason(False)}"}
    opts["lockstep"] = True
    run_dir = Path(task.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    with bundled_mock(mission_file.resolve(), 1.0, log_dir=run_dir / "mock", options=opts,
                      max_wall_s=task.timeout_s) as mock:
        res = run_mission(mission, mock.gcs_url, run_dir, lockstep=True, plan=plan)
    s = res.summary or {}
    row: dict[str, Any] = {k: s.get(k) for k in SUMMARY_KEYS}
    row["exit_code"] = int(res.exit_code)
    row["min_clearance_flight_m"] = _flight_clearance(run_dir / "mock" / "state.csv",
                                                      list(mission.obstacles))
    row.update(vehicle_figures(run_dir, mission))
    return row


def vehicle_figures(run_dir: Path, mission: Any) -> dict[str, Any]:
    """The figures of a run directory computed from its records (see the module docstring)."""
    out: dict[str, Any] = {}
    try:
        audit = audit_vehicle_log(run_dir / "mock",
                                  list(np.broadcast_to(mission.vehicle.model.u_max, 4)),
                                  [list(mission.obstacles)])
        clear = [c for f in audit.flights for c in f.min_clearance_m if math.isfinite(c)]
        out.update(vehicle_u_max_excess=audit.u_max_excess,
                   armed_obstacle_entries=audit.obstacle_entries,
                   min_clearance_armed_m=min(clear) if clear else None,
                   vehicle_log_problems=json.dumps(list(audit.problems)) if audit.problems
                   else None)
    except (OSError, ValueError, KeyError) as exc:
        out["vehicle_log_problems"] = json.dumps([f"{type(exc).__name__}: {exc}"])
    check = check_record(run_dir)
    out["record_problems"] = json.dumps(list(check.problems)) if check.problems else None
    return out
