"""Pure parts of the flight engine: grid arithmetic, vehicle-time waits, preflight checks,
the limit verdict. Numbers only: no threads, no sockets."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from gcs.engine import Interrupt, Outcome, Phase, PreflightCheck, Result, preflight_report
from gcs.engine.clock import telemetry_lost, wait_verdict
from gcs.engine.summary import limit_breaches, verdict
from gcs.engine.tracking import next_tick
from gcs.link import TelemetryState, mavlink
from gcs.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
CTRL_OK = PreflightCheck("controller", True, "ready")


# ------------------------------------------------------------------ the control grid
def test_state_on_its_tick_misses_nothing():
    # grid 0, 50, 100 ms; tolerance 12.5 ms; waiting for tick 50: a state at 48 ms answers it
    t = next_tick(50.0, 48.0, 50.0, 12.5, first=False)
    assert (t.tick_ms, t.next_ms, t.missed) == (100.0, 87.5, 0)


def test_state_two_periods_late_counts_two_missed():
    # waiting for tick 150; a state at 251 ms answers tick 250: 150 and 200 were missed
    t = next_tick(150.0, 251.0, 50.0, 12.5, first=False)
    assert (t.tick_ms, t.next_ms, t.missed) == (300.0, 287.5, 2)


def test_nothing_missed_before_the_first_step():
    t = next_tick(0.0, 251.0, 50.0, 12.5, first=True)
    assert t.missed == 0 and t.tick_ms == 300.0


@settings(max_examples=300, deadline=None)
@given(
    tick=st.floats(0, 1e6),
    periods_late=st.floats(-0.25, 100.0),
    delta=st.floats(10.0, 200.0),
)
@example(tick=524279.0, periods_late=0.75, delta=12.044043487926274)  # on a tick, to the bit
def test_the_state_answers_the_last_tick_within_tolerance(tick, periods_late, delta):
    tol = delta / 4.0
    t_state = tick + periods_late * delta  # at most tol early: the loop waits for tick - tol
    t = next_tick(tick, t_state, delta, tol, first=False)
    k = t.missed + 1
    answered = tick + t.missed * delta
    assert t.tick_ms == pytest.approx(tick + k * delta)
    # a state exactly tol before a tick may answer it or the previous one: which is decided by
    # the last bit of the sum, so both sides get a rounding allowance (relative to the times)
    eps = 1e-9 * max(1.0, abs(t_state)) + 1e-9
    assert answered <= t_state + tol + eps
    assert t_state + tol <= t.tick_ms + eps
    assert t.next_ms == pytest.approx(t.tick_ms - tol)


# ------------------------------------------------------------------ vehicle-time waits
def verdict_at(**kw):
    base = dict(
        start_vehicle_ms=10_000.0,
        budget_s=5.0,
        vehicle_ms=10_000.0,
        last_rx_wall=100.0,
        start_wall=100.0,
        now_wall=100.0,
        telemetry_timeout_s=0.5,
        time_scale=10.0,
    )
    base.update(kw)
    return wait_verdict(**base)


def test_wait_expires_on_vehicle_time_not_wall_time():
    # --speed 10: 5 s of vehicle time is 0.5 s of wall time
    assert not verdict_at(vehicle_ms=14_900.0, last_rx_wall=100.49, now_wall=100.5).expired
    v = verdict_at(vehicle_ms=15_100.0, last_rx_wall=100.51, now_wall=100.51)
    assert v.expired and "vehicle time" in v.why


def test_a_frozen_vehicle_clock_under_the_dead_bound_does_not_expire():
    # the vehicle froze at 12 s for 0.9 s of wall time (9 s of scaled time): not expired
    assert not verdict_at(vehicle_ms=12_000.0, last_rx_wall=100.2, now_wall=101.1).expired


def test_no_telemetry_beyond_the_unscaled_dead_bound_expires():
    v = verdict_at(vehicle_ms=12_000.0, last_rx_wall=100.2, now_wall=101.3)
    assert v.expired and "link dead" in v.why
    # the bound is max(timeout, 1 s): a 2.5 s timeout waits 2.5 s of wall time
    assert not verdict_at(
        vehicle_ms=12_000.0, last_rx_wall=100.2, now_wall=102.6, telemetry_timeout_s=2.5
    ).expired


def test_a_crawling_vehicle_clock_is_bounded():
    # messages keep coming but the clock barely moves: bounded by budget/speed * 20 + 1 s
    v = verdict_at(vehicle_ms=10_001.0, last_rx_wall=111.0, now_wall=111.1)
    assert v.expired and "too slow" in v.why


def test_telemetry_lost_rule():
    kw = dict(last_state_ms=10_000.0, telemetry_timeout_s=0.5)
    # positions stop but the vehicle's clock runs on (other messages): lost after 1 s
    assert not telemetry_lost(vehicle_ms=10_900.0, last_rx_wall=5.0, now_wall=5.0, **kw)
    assert telemetry_lost(vehicle_ms=11_100.0, last_rx_wall=5.0, now_wall=5.0, **kw)
    # nothing at all: lost after the unscaled dead bound, whatever the vehicle's speed
    assert not telemetry_lost(vehicle_ms=10_000.0, last_rx_wall=5.0, now_wall=5.9, **kw)
    assert telemetry_lost(vehicle_ms=10_000.0, last_rx_wall=5.0, now_wall=6.1, **kw)
    assert telemetry_lost(vehicle_ms=None, last_rx_wall=None, now_wall=0.0, **kw)


# ------------------------------------------------------------------ preflight
def ready_vehicle(now: float = 50.0) -> TelemetryState:
    """A landed, disarmed, healthy PX4 vehicle with fresh state at wall time ``now``."""
    return TelemetryState(
        connected=True,
        autopilot=mavlink.MAV_AUTOPILOT_PX4,
        base_mode=mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        custom_mode=(4 << 16) | (3 << 24),
        heartbeat_wall=now,
        heartbeats=3,
        pos_ned=(1.0, 2.0, -0.0),
        vel_ned=(0.0, 0.0, 0.0),
        lpn_time_ms=5000,
        lpn_wall=now,
        yaw_ned=0.0,
        att_time_ms=5000,
        att_wall=now,
        landed_state=mavlink.MAV_LANDED_STATE_ON_GROUND,
        ess_wall=now,
        sensors_present=7,
        sensors_enabled=7,
        sensors_health=7,
        sys_status_wall=now,
        battery_remaining_pct=80,
        vehicle_time_ms=5000,
        vehicle_time_wall=now,
    )


@pytest.fixture(scope="module")
def hover():
    return load_mission(ROOT / "missions" / "hover.toml")


def failed(report) -> set[str]:
    return {c.name for c in report.checks if c.blocking and not c.ok}


def test_preflight_passes_a_ready_vehicle(hover):
    r = preflight_report(ready_vehicle(), hover, CTRL_OK, now_wall=50.1)
    assert r.ok and failed(r) == set()
    # the start state: above the vehicle (ENU: north 1 -> y, east 2 -> x) at take-off height
    assert r.x0[:3] == pytest.approx([2.0, 1.0, hover.vehicle.takeoff_altitude])
    assert r.theorem_margin is not None and "Theorem 1" in r.theorem_note


@pytest.mark.parametrize(
    ("change", "check"),
    [
        (dict(base_mode=mavlink.MAV_MODE_FLAG_SAFETY_ARMED), "disarmed"),
        (dict(landed_state=mavlink.MAV_LANDED_STATE_IN_AIR), "landed"),
        (dict(sensors_health=3), "health"),
        (dict(battery_remaining_pct=10), "battery"),
        (dict(connected=False), "link"),
        (dict(pos_ned=None), "telemetry"),
    ],
)
def test_preflight_blocks_on_each_vehicle_fault(hover, change, check):
    r = preflight_report(replace(ready_vehicle(), **change), hover, CTRL_OK, now_wall=50.1)
    assert not r.ok and check in failed(r)


def test_preflight_stale_rule_is_vehicle_time_and_unscaled_wall(hover):
    st = replace(ready_vehicle(), vehicle_time_ms=5000 + 600)  # state 0.6 s old (vehicle)
    assert "telemetry" in failed(preflight_report(st, hover, CTRL_OK, now_wall=50.1))
    # 0.9 s of wall time with the vehicle's clock stopped: fresh
    assert preflight_report(ready_vehicle(), hover, CTRL_OK, now_wall=50.9).ok
    assert "telemetry" in failed(preflight_report(ready_vehicle(), hover, CTRL_OK, now_wall=51.1))


def test_preflight_unknown_autopilot_warns_only(hover):
    st = replace(ready_vehicle(), autopilot=mavlink.MAV_AUTOPILOT_OPENPILOT)
    r = preflight_report(st, hover, CTRL_OK, now_wall=50.1)
    assert r.ok and any(c.name == "autopilot" and not c.ok and not c.blocking for c in r.checks)


def test_preflight_names_ardupilot_modes_and_refuses_a_non_copter(hover):
    copter = replace(
        ready_vehicle(),
        autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        vehicle_type=mavlink.MAV_TYPE_QUADROTOR,
        custom_mode=0,  # STABILIZE
    )
    r = preflight_report(copter, hover, CTRL_OK, now_wall=50.1)
    ap = next(c for c in r.checks if c.name == "autopilot")
    assert r.ok and ap.ok and "ArduPilot" in ap.detail
    assert "GUIDED" in ap.detail and "BRAKE" in ap.detail and "LAND" in ap.detail
    # a Plane (MAV_TYPE_FIXED_WING) numbers its modes differently: not flown
    plane = replace(copter, vehicle_type=mavlink.MAV_TYPE_FIXED_WING)
    assert "vehicle type" in failed(preflight_report(plane, hover, CTRL_OK, now_wall=50.1))
    # the autopilot's preflight I/O checks block like any other
    bad = PreflightCheck("failsafe", False, "GUID_TIMEOUT not read (no PARAM_VALUE)")
    r2 = preflight_report(copter, hover, CTRL_OK, now_wall=50.1, autopilot_checks=(bad,))
    assert not r2.ok and "GUID_TIMEOUT not read" in r2.failures()


def test_preflight_controller_failure_blocks(hover):
    bad = PreflightCheck("controller", False, "NMPC build failed: boom")
    r = preflight_report(ready_vehicle(), hover, bad, now_wall=50.1)
    assert not r.ok and "controller: NMPC build failed: boom" in r.failures()


# ------------------------------------------------------------------ verdict, enums
def metrics(**kw):
    m = dict(u_max_violations=0, max_err_m=0.2, min_clearance_m=[])
    m.update(kw)
    return m


def test_limit_breaches_name_each_breach(hover):
    assert limit_breaches(hover, metrics()) == ""
    lim = hover.safety.max_tracking_error
    text = limit_breaches(hover, metrics(u_max_violations=3, max_err_m=lim + 0.5))
    assert "3 setpoints above u_max" in text and f"> {lim} m" in text
    within, reason = verdict(hover, "completed", "mission flown", metrics(u_max_violations=1))
    assert not within and reason.startswith("mission flown, but outside its limits")
    assert verdict(hover, "aborted", "operator abort", metrics()) == (True, "operator abort")


def test_enum_values_are_the_strings_users_see():
    assert Phase.PREFLIGHT_OK == "preflight ok" and f"{Phase.TRACKING}" == "tracking"
    assert [r.value for r in Result] == ["completed", "aborted", "failed"]
    assert Outcome.COMPLETED == "completed" and Interrupt.for_limit("hold") == "limit_hold"
    assert np.array([Phase.HOLD]).tolist() == ["hold"]


# ------------------------------------------------------------------ the gate's wall age
class _GateLink:
    """Just what Procedures.send_gated touches: a connected state 0.05 s old in vehicle time
    whose wall stamp is 1.1 s before the link's "now" (a starved station, a barrier's reply)."""

    def __init__(self, lockstep: bool) -> None:
        self.lockstep = lockstep
        self.sent: list[np.ndarray] = []
        self.state = TelemetryState(
            connected=True, pos_ned=(0.0, 0.0, -1.5), vel_ned=(0.0, 0.0, 0.0), yaw_ned=0.0,
            lpn_time_ms=1000, att_time_ms=1000, vehicle_time_ms=1050, lpn_wall=100.0,
            att_wall=100.0)

    def telemetry(self) -> TelemetryState:
        return self.state

    def now_wall(self) -> float:
        return 101.1

    def send_body_velocity_setpoint(self, u: np.ndarray) -> bool:
        self.sent.append(np.asarray(u))
        return True


@pytest.mark.parametrize("lockstep", [True, False])
def test_in_lockstep_wall_time_never_makes_a_state_stale(lockstep: bool) -> None:
    """On the wall clock a state 1.1 s old in wall time is stale (no setpoint); in lockstep the
    world waits for the station, so only its vehicle-time age (0.05 s) counts."""
    import threading
    from types import SimpleNamespace

    from gcs.engine.procedures import Procedures
    from gcs.safety import Limits, SafetyMonitor

    m = load_mission(ROOT / "missions" / "hover.toml")
    link = _GateLink(lockstep)
    proc = object.__new__(Procedures)
    proc.safety = SafetyMonitor(Limits.from_mission(m.safety, np.ones(4), m.obstacles))
    proc.emit = lambda *a, **k: None
    proc.state = SimpleNamespace(lock=threading.Lock(), last_u_sent=None,
                                 stream_send_vehicle_ms=0.0)
    proc._link_of = lambda: link
    st = link.telemetry()
    dec, age_v, age_w = proc.send_gated(np.zeros(4), st, st.state_enu(), None, 1.0)
    assert (round(age_v, 3), round(age_w, 3)) == (0.05, 1.1)
    assert (len(link.sent) == 1) is lockstep and (dec.u is not None) is lockstep
