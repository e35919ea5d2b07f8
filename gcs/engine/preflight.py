"""Preflight: a pure function of (telemetry, mission, controller readiness) -> report, and the
mission's own numbers (Lemma 1 bounds, Theorem 1 at the start state) that need no vehicle.

Nothing here does I/O or reads a clock: the caller passes the telemetry snapshot and the
wall time it was taken at. Paper frame (ENU m, rad); ages in s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.lyapunov import auxiliary_law
from controller.reference import LemmaBounds
from controller.theorem import Theorem1Result, theorem1_check
from gcs.autopilot import autopilot_for, autopilot_or_default, registered
from gcs.engine.types import PreflightCheck, PreflightReport
from gcs.link import TelemetryState, mavlink
from gcs.mission import Mission
from gcs.plan import PlanReport
from gcs.safety import is_stale

#: Lowest battery charge (%) preflight accepts.
MIN_BATTERY_PCT = 20
#: Invalid state telemetry (non-finite, absurd, time going backwards) within this many wall
#: seconds before preflight blocks arming: the estimator is not to be trusted yet.
INVALID_QUIET_S = 2.0


@dataclass(frozen=True)
class MissionNumbers:
    """Preflight figures that need no vehicle: Lemma 1 bounds and Theorem 1 at the start state."""

    bounds: LemmaBounds
    theorem: Theorem1Result
    start_state: np.ndarray  # (8,) assumed state at OFFBOARD start (hover at take-off point)
    start_error_m: float
    h0: np.ndarray  # h(x0) (4,), unsaturated


def mission_numbers(mission: Mission, x0: np.ndarray | None = None) -> MissionNumbers:
    """Theorem 1 at ``x0`` (default: hovering above home at the take-off altitude, facing the
    reference's initial heading) against the reference over the planned tracking time."""
    ref0 = mission.reference.sample(0.0)
    if x0 is None:
        x0 = np.array([0.0, 0.0, mission.vehicle.takeoff_altitude, ref0.eta[3], 0, 0, 0, 0])
    bounds = mission.reference.bounds(0.0, mission.plan.track_duration_s)
    gains = mission.controller.gains
    res = theorem1_check(mission.vehicle.model, gains, bounds, x0, ref0)
    h0 = auxiliary_law(x0, ref0, mission.vehicle.model, gains)
    err = float(np.linalg.norm(ref0.eta[:3] - x0[:3]))
    return MissionNumbers(bounds, res, x0, err, h0)


def start_state(mission: Mission, st: TelemetryState) -> np.ndarray:
    """The predicted OFFBOARD start state: above the vehicle's position at the take-off
    altitude, facing the reference's initial heading, at rest (8,)."""
    ref0 = mission.reference.sample(0.0)
    p = st.state_enu()[0:3] if st.has_state() else np.zeros(3)
    return np.array([p[0], p[1], mission.vehicle.takeoff_altitude, ref0.eta[3], 0, 0, 0, 0])


def _unhealthy(st: TelemetryState) -> int:
    """SYS_STATUS sensor bits present+enabled but not healthy."""
    return (st.sensors_present & st.sensors_enabled) & ~st.sensors_health


def vehicle_checks(
    st: TelemetryState, now_wall: float, telemetry_timeout_s: float
) -> list[PreflightCheck]:
    """The checks on the vehicle's telemetry ``st`` taken at wall time ``now_wall``: the link
    and the autopilot (with its own checks), the state telemetry, then the vehicle's status
    (landed, disarmed, healthy, charged)."""
    checks = [
        PreflightCheck(
            "link",
            st.connected and not st.link_lost,
            f"{st.autopilot_name}, mode {st.mode_name}" if st.connected else "no vehicle heartbeat",
        )
    ]
    checks += _autopilot_checks(st)
    checks += _telemetry_checks(st, now_wall, telemetry_timeout_s)
    checks += _status_checks(st)
    return checks


def _autopilot_checks(st: TelemetryState) -> list[PreflightCheck]:
    """The autopilot module picked from HEARTBEAT (none: a non-blocking failure, flown with
    the default's modes) and the module's own checks on ``st``."""
    ap = autopilot_for(st.autopilot)
    if ap is None:
        return [
            PreflightCheck(
                "autopilot",
                False,
                f"{st.autopilot_name}: no autopilot module (known: "
                f"{', '.join(a.name for a in registered())}); flown with "
                f"{autopilot_or_default(None).name}'s modes",
                blocking=False,
            )
        ]
    return [
        PreflightCheck(
            "autopilot",
            True,
            f"{ap.name}: setpoints in {ap.external_name}, Hold {ap.hold_name}, "
            f"land {ap.land_name}",
        ),
        *(PreflightCheck(c.name, c.ok, c.detail, c.blocking) for c in ap.vehicle_checks(st)),
    ]


def _telemetry_checks(
    st: TelemetryState, now_wall: float, telemetry_timeout_s: float
) -> list[PreflightCheck]:
    """The state telemetry fresh, and no invalid state message in the last
    :data:`INVALID_QUIET_S` wall seconds."""
    age_v, age_w = st.state_age(now_wall)
    fresh = st.has_state() and not is_stale(age_v, age_w, telemetry_timeout_s)
    recent_invalid = st.invalid_wall is not None and not (
        now_wall - st.invalid_wall > INVALID_QUIET_S
    )
    return [
        PreflightCheck(
            "telemetry",
            fresh,
            "LOCAL_POSITION_NED + ATTITUDE fresh"
            if fresh
            else f"state missing or stale (age {age_v:.2f} s vehicle, {age_w:.2f} s wall)",
        ),
        PreflightCheck(
            "telemetry valid",
            not recent_invalid,
            f"{st.invalid_count} invalid state message(s) refused, the last "
            f"{now_wall - st.invalid_wall:.1f} s ago: {st.invalid_reason}"
            if recent_invalid and st.invalid_wall is not None
            else (
                f"no invalid state message in the last {INVALID_QUIET_S:g} s "
                f"({st.invalid_count} refused in all)"
            ),
        ),
    ]


def _status_checks(st: TelemetryState) -> list[PreflightCheck]:
    """Landed (EXTENDED_SYS_STATE), disarmed, sensors healthy (SYS_STATUS) and, when the
    vehicle reports it, the battery at least :data:`MIN_BATTERY_PCT`."""
    healthy = st.sys_status_wall is not None and st.sensors_healthy
    checks = [
        PreflightCheck(
            "landed",
            st.ess_wall is not None and st.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
            f"landed state {st.landed_state_name}"
            if st.ess_wall is not None
            else "no EXTENDED_SYS_STATE",
        ),
        PreflightCheck("disarmed", not st.armed, "armed!" if st.armed else "disarmed"),
        PreflightCheck(
            "health",
            healthy,
            "SYS_STATUS sensors healthy"
            if healthy
            else (
                "no SYS_STATUS"
                if st.sys_status_wall is None
                else f"unhealthy sensors 0x{_unhealthy(st):x}"
            ),
        ),
    ]
    if st.battery_remaining_pct is not None:
        checks.append(
            PreflightCheck(
                "battery",
                st.battery_remaining_pct >= MIN_BATTERY_PCT,
                f"{st.battery_remaining_pct} %",
            )
        )
    return checks


def preflight_report(
    st: TelemetryState,
    mission: Mission,
    controller_check: PreflightCheck,
    *,
    now_wall: float,
    autopilot_checks: tuple[PreflightCheck, ...] = (),
    plan_check: PreflightCheck | None = None,
    backend_check: PreflightCheck | None = None,
) -> PreflightReport:
    """The preflight report for ``mission`` given the vehicle's telemetry ``st`` (taken at
    monotonic wall time ``now_wall``), the controller's readiness ``controller_check`` and the
    checks of the autopilot's preflight I/O ``autopilot_checks`` (ArduPilot: GUID_TIMEOUT).
    ``ok`` when every blocking check passed; Theorem 1 is evaluated at the predicted start
    state and reported, never blocking. ``plan_check``: the whole-flight plan's verdict
    (``gcs.plan.plan_report``; blocking when it refuses the mission). ``backend_check``: a
    non-blocking warning about the NMPC's solver back-end (no compiler: a slower step)."""
    checks = [PreflightCheck("mission", True, f"{mission.name} valid ({mission.path})")]
    if plan_check is not None:
        checks.append(plan_check)
    checks += vehicle_checks(st, now_wall, mission.safety.telemetry_timeout_s)
    checks += list(autopilot_checks)
    checks.append(controller_check)
    if backend_check is not None:
        checks.append(backend_check)
    margin: float | None = None
    satisfied: bool | None = None
    terms: dict[str, float] = {}
    x0 = np.zeros(8)
    try:
        x0 = start_state(mission, st)
        res = mission_numbers(mission, x0).theorem
        margin, satisfied, terms = float(res.margin), bool(res.satisfied), dict(res.terms)
        if satisfied:
            note = f"Theorem 1 holds at the start state: margin {margin:+.3f}"
        else:
            note = (
                f"Theorem 1 not certified at the start state (margin {margin:+.3f}): its "
                "sufficient condition for recursive feasibility fails, so feasibility is not "
                "guaranteed in advance (advisory, not blocking; the paper's own mission fails it "
                "too); an infeasible (1d) is relaxed or falls back per [controller] "
                "infeasible_constraint, and the record counts such steps"
            )
    except Exception as exc:
        note = f"Theorem 1 not evaluated: {exc}"
    ok = all(c.ok for c in checks if c.blocking)
    return PreflightReport(ok, tuple(checks), margin, satisfied, terms, note, x0.tolist())


def plan_check(plan: PlanReport, strict: bool) -> PreflightCheck:
    """The whole-flight plan as a preflight check: blocking when refused (``strict``: any
    warning too), else a one-line account (margin, planned routes, first warning)."""
    if plan.refused(strict):
        tag = " (strict: warnings are errors)" if strict and not plan.errors else ""
        return PreflightCheck("plan", False, f"mission refused{tag}: {plan.reason(strict)}")
    rerouted = [p.phase for p in plan.phases if p.rerouted]
    detail = f"whole flight clear of every obstacle (margin {plan.margin_m:.2f} m)"
    if rerouted:
        detail += "; planned routes for " + ", ".join(rerouted)
    if plan.warnings:
        detail += f"; {len(plan.warnings)} warning(s): {plan.warnings[0]}"
    return PreflightCheck("plan", True, detail)
