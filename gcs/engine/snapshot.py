"""The UI's view of a flight session: :func:`build_snapshot` reads the link's telemetry and the
session's shared state once, under the state's lock, into a :class:`SessionSnapshot` (paper
frame ENU/FLU, vehicle time s). The mission's progress, elapsed and remaining time are in
reference time (the governed clock s of :mod:`gcs.engine.progress`, which the start ramp and
the progress governor slow): ``remaining_s`` is reference time still to fly, a lower bound on
the vehicle time. Cheap; any thread, any rate."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from gcs.autopilot import autopilot_or_default
from gcs.engine.state import FlightState
from gcs.engine.types import LinkStatus, SessionSnapshot
from gcs.link import TelemetryState, VehicleLink
from gcs.mission import Mission
from gcs.safety import SafetyMonitor


def build_snapshot(
    link: VehicleLink | None,
    state: FlightState,
    mission: Mission,
    safety: SafetyMonitor,
    run_dir: Path,
) -> SessionSnapshot:
    """A consistent view of one session for a UI: telemetry, phase, result, controller figures."""
    st = link.telemetry() if link is not None else TelemetryState()
    now = time.monotonic()
    s = state
    with s.lock:
        solve = list(s.solve_ms)
        step = s.last_step
        t_ref = s.t_ref
        phase, result, reason = s.phase, s.result, s.reason
        u_sent = None if s.last_u_sent is None else s.last_u_sent.tolist()
        steps, missed = s.steps, s.missed_periods
        wind = None if s.wind_estimate is None else [float(w) for w in s.wind_estimate]
    dur = float(mission.plan.track_duration_s)
    pos = vel = None
    yaw = yaw_rate = None
    if st.has_state():
        x = st.state_enu()
        pos, vel, yaw, yaw_rate = x[0:3].tolist(), x[4:7].tolist(), float(x[3]), float(x[7])
    link_status = (
        LinkStatus.DISCONNECTED if not st.connected
        else (LinkStatus.LOST if st.link_lost else LinkStatus.CONNECTED)
    )
    trip = safety.tripped
    ap = autopilot_or_default(st.autopilot)
    return SessionSnapshot(
        phase=phase,
        link_status=link_status,
        heartbeat_age_s=None if st.heartbeat_wall is None else now - st.heartbeat_wall,
        autopilot=st.autopilot_name,
        mode=st.mode_name,
        hold_mode=ap.hold_name,
        land_mode=ap.land_name,
        external_mode=ap.external_name,
        armed=st.armed,
        landed_state=st.landed_state_name,
        battery_voltage_v=st.battery_voltage_v,
        battery_remaining_pct=st.battery_remaining_pct,
        position_enu=pos,
        velocity_body=vel,
        yaw_rad=yaw,
        yaw_rate_rad_s=yaw_rate,
        vehicle_time_s=None if st.vehicle_time_ms is None else st.vehicle_time_ms / 1000.0,
        progress=min(1.0, max(0.0, t_ref / dur)) if dur > 0 else 0.0,
        elapsed_s=t_ref,
        remaining_s=max(0.0, dur - t_ref),
        last_step=step,
        last_u_sent=u_sent,
        solve_ms_median=float(np.median(solve)) if solve else None,
        solve_ms_p99=float(np.percentile(solve, 99)) if solve else None,
        fallbacks=safety.fallbacks,
        V=None if step is None else float(step.V),
        margin=None if step is None else float(step.margin),
        safety_counts=safety.counts_copy(),
        missed_periods=missed,
        steps=steps,
        setpoints_sent=0 if link is None else link.sent_setpoints,
        run_dir=str(run_dir),
        result=result,
        reason=reason,
        tripped="" if trip is None else trip.message,
        wind_estimate=wind,
    )
