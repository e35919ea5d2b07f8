"""Safety monitor (gcs.safety): pure logic, no network."""

from __future__ import annotations

import math
import threading
import time
from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.safety import Limits, SafetyMonitor, is_stale, link_dead_wall_s, within_u_max

U_MAX = np.array([1.0, 0.8, 0.5, 1.2])


def limits(action: str = "land", timeout: float = 0.5) -> Limits:
    return Limits(
        u_max=U_MAX,
        geofence_min=np.array([-5.0, -5.0, -0.5]),
        geofence_max=np.array([5.0, 5.0, 4.0]),
        max_altitude=3.0,
        max_tracking_error=1.0,
        telemetry_timeout_s=timeout,
        abort_action=action,  # type: ignore[arg-type]
    )


X_OK = np.array([0.0, 0.0, 1.5, 0.0, 0, 0, 0, 0])
REF_OK = np.array([0.2, 0.0, 1.5, 0.0])


def gate(mon: SafetyMonitor, u, x=X_OK, ref=REF_OK, age_v=0.01, age_w=0.01, **kw):
    return mon.gate(
        np.asarray(u, dtype=float),
        x=x,
        ref_eta=ref,
        t=1.0,
        age_vehicle_s=age_v,
        age_wall_s=age_w,
        **kw,
    )


def test_nominal_setpoint_passes_unchanged():
    mon = SafetyMonitor(limits())
    d = gate(mon, [0.5, -0.2, 0.1, 0.3])
    assert d.send and d.action == "continue" and not d.fallback
    np.testing.assert_array_equal(d.u, [0.5, -0.2, 0.1, 0.3])
    assert sum(mon.counts.values()) == 0


def test_stale_in_vehicle_time_blocks_the_setpoint():
    mon = SafetyMonitor(limits(timeout=0.5))
    d = gate(mon, [0.1, 0, 0, 0], age_v=0.6, age_w=0.0)
    assert d.u is None and not d.send
    assert mon.counts["stale_telemetry"] == 1


def test_wall_stall_at_speed_is_not_stale_vehicle_time_rules():
    # a 0.5 s wall stall at --speed 10 froze the vehicle's clock too: its state is fresh in
    # vehicle time, and 0.5 s of wall time is below the (unscaled) dead-link bound of 1 s
    mon = SafetyMonitor(limits(timeout=0.5), time_scale=10.0)
    assert gate(mon, [0, 0, 0, 0], age_v=0.05, age_w=0.5).send
    assert mon.counts["stale_telemetry"] == 0


def test_dead_link_bound_is_unscaled_wall_time():
    # timeout 0.5 s -> dead-link bound max(0.5, 1.0) = 1.0 s of wall time at any speed
    assert link_dead_wall_s(0.5) == 1.0
    assert link_dead_wall_s(2.5) == 2.5
    for speed in (1.0, 10.0):
        mon = SafetyMonitor(limits(timeout=0.5), time_scale=speed)
        assert not mon.is_stale(0.0, 0.99)
        assert mon.is_stale(0.0, 1.01)
        assert mon.is_stale(0.51, 0.0)
    assert is_stale(math.nan, 0.0, 0.5) and is_stale(0.0, math.nan, 0.5)


def test_concurrent_callers_lose_no_counts():
    """The link thread (link_lost), operator threads (operator_abort) and the control thread
    (gate) call the monitor at once: every event is counted, once. A Counter whose increment
    yields the GIL between read and write makes an unlocked read-modify-write lose updates."""

    class SlowCounter(Counter):
        def __getitem__(self, key: str) -> int:
            v = super().__getitem__(key)
            time.sleep(0)  # let another thread run between the read and the write
            return v

        def __missing__(self, key: str) -> int:
            return 0

    mon = SafetyMonitor(limits())
    mon.counts = SlowCounter()
    n_threads, n_each = 6, 300
    start = threading.Barrier(n_threads)

    def external(i: int) -> None:
        start.wait()
        for _ in range(n_each):
            mon.record_external("operator_abort", "critical", f"thread {i}")

    def gating() -> None:
        start.wait()
        for _ in range(n_each):
            gate(mon, [2.0, 0, 0, 0])  # above u_max: one u_max_violation each

    threads = [threading.Thread(target=external, args=(i,)) for i in range(n_threads - 1)]
    threads.append(threading.Thread(target=gating))
    for t in threads:
        t.start()
    for t in threads:
        t.join(30.0)
    assert mon.counts_copy()["operator_abort"] == (n_threads - 1) * n_each
    assert mon.counts_copy()["u_max_violation"] == n_each
    assert len(mon.events_copy()) == n_threads * n_each
    assert mon.u_max_violations == n_each


def test_infinite_age_is_stale():
    mon = SafetyMonitor(limits())
    assert gate(mon, [0, 0, 0, 0], age_v=math.inf, age_w=math.inf).u is None


@pytest.mark.parametrize("action", ["hold", "land"])
def test_geofence_triggers_abort_action(action):
    mon = SafetyMonitor(limits(action))
    x = X_OK.copy()
    x[0] = 5.5
    d = gate(mon, [0, 0, 0, 0], x=x, ref=np.array([5.5, 0, 1.5, 0]))
    assert d.action == action
    assert mon.counts["geofence"] == 1
    assert mon.tripped is not None and mon.tripped.kind == "geofence"


def test_altitude_limit_inside_geofence():
    mon = SafetyMonitor(limits("hold"))
    x = X_OK.copy()
    x[2] = 3.2  # inside the 4 m geofence, above the 3 m max_altitude
    d = gate(mon, [0, 0, 0, 0], x=x, ref=np.array([0, 0, 3.2, 0]))
    assert d.action == "hold" and mon.counts["altitude"] == 1 and mon.counts["geofence"] == 0


def test_tracking_error_is_the_3d_position_distance():
    mon = SafetyMonitor(limits())
    # 0.6 m in x and 0.6 m in z: 0.85 m < 1.0 m
    assert gate(mon, [0, 0, 0, 0], ref=np.array([0.6, 0, 2.1, 3.0])).action == "continue"
    # 0.8 m and 0.8 m: 1.13 m > 1.0 m (yaw error plays no part)
    assert gate(mon, [0, 0, 0, 0], ref=np.array([0.8, 0, 2.3, 0])).action == "land"
    assert mon.counts["tracking_error"] == 1


def test_nonfinite_output_uses_finite_fallback():
    mon = SafetyMonitor(limits())
    d = gate(mon, [math.nan, 0, 0, 0], h_saturated=np.array([0.2, 0.1, 0, 0]))
    assert d.fallback and d.send
    np.testing.assert_array_equal(d.u, [0.2, 0.1, 0, 0])
    assert mon.counts["nonfinite_u"] == 1 and mon.fallbacks == 1


def test_nonfinite_output_and_fallback_sends_nothing_and_aborts():
    mon = SafetyMonitor(limits("hold"))
    d = gate(mon, [math.inf, 0, 0, 0], h_saturated=np.array([math.nan, 0, 0, 0]))
    assert d.u is None and d.action == "hold"


def test_output_above_u_max_is_clipped_and_counted():
    mon = SafetyMonitor(limits())
    d = gate(mon, [1.5, -0.9, 0.2, 0.0])
    np.testing.assert_array_equal(d.u, [1.0, -0.8, 0.2, 0.0])
    assert d.clipped and mon.u_max_violations == 1


def test_exactly_u_max_is_not_a_violation():
    mon = SafetyMonitor(limits())
    d = gate(mon, U_MAX.copy())
    assert not d.clipped and mon.u_max_violations == 0


def test_controller_fallback_and_missed_deadline_are_flagged_and_counted():
    mon = SafetyMonitor(limits())
    d1 = gate(mon, [0.1, 0, 0, 0], controller_fallback=True, fallback_reason="solver failed")
    d2 = gate(mon, [0.1, 0, 0, 0], deadline_missed=True)
    assert d1.fallback and d2.fallback
    assert mon.fallbacks == 2 and mon.missed_deadlines == 1
    reasons = [e.data.get("reason") for e in mon.events if e.kind == "fallback"]
    assert reasons == ["solver failed", "missed deadline"]


def test_external_events_are_counted():
    mon = SafetyMonitor(limits())
    mon.record_external("link_lost", "critical", "no heartbeat")
    mon.record_external("operator_abort", "critical", "abort", action="hold")
    assert mon.counts["link_lost"] == 1 and mon.counts["operator_abort"] == 1
    assert [e.as_dict()["kind"] for e in mon.events] == ["link_lost", "operator_abort"]


def test_limits_from_mission_rejects_unknown_action():
    class S:
        geofence_min = [-1, -1, -1]
        geofence_max = [1, 1, 1]
        max_altitude = 1.0
        max_tracking_error = 1.0
        telemetry_timeout_s = 0.5
        abort_action = "rtl"

    with pytest.raises(ValueError, match="abort_action"):
        Limits.from_mission(S, U_MAX)


finite_or_not = st.one_of(
    st.floats(min_value=-1e6, max_value=1e6),
    st.just(math.nan),
    st.just(math.inf),
    st.just(-math.inf),
)


@settings(max_examples=300, deadline=None)
@given(
    u=st.lists(finite_or_not, min_size=4, max_size=4),
    h=st.lists(finite_or_not, min_size=4, max_size=4),
    age_v=st.floats(min_value=0, max_value=2),
    age_w=st.floats(min_value=0, max_value=2),
    fb=st.booleans(),
)
def test_nothing_leaves_outside_u_max_or_non_finite(u, h, age_v, age_w, fb):
    mon = SafetyMonitor(limits(), time_scale=3.0)
    d = gate(
        mon,
        u,
        age_v=age_v,
        age_w=age_w,
        h_saturated=np.clip(h, -U_MAX, U_MAX),
        controller_fallback=fb,
    )
    if d.u is not None:
        assert np.all(np.isfinite(d.u))
        assert np.all(np.abs(d.u) <= U_MAX)
        assert not mon.is_stale(age_v, age_w)


def test_within_u_max():
    assert within_u_max(np.array([1.0, 0.8, -0.5, 1.2]), U_MAX)
    assert not within_u_max(np.array([1.0, 0.81, 0, 0]), U_MAX)
    assert not within_u_max(np.array([math.nan, 0, 0, 0]), U_MAX)
