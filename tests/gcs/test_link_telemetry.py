"""gcs.link.telemetry without sockets: messages are encoded by pymavlink's MAVLink encoder
(a vehicle's sysid/compid in the header), parsed back, and fed to the decoding table.

Checks the decoded state against the MAVLink definitions (fields, units, frames) and the
invalid-telemetry contract: hostile values and time going backwards are never applied,
always counted, and ``state_enu()`` stays finite.
"""

from __future__ import annotations

import math
import os
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from gcs.link.telemetry import (  # noqa: E402
    HANDLERS,
    MAX_ANGLE_RAD,
    MAX_POSITION_M,
    MAX_RATE_RAD_S,
    MAX_VELOCITY_MPS,
    TelemetryState,
    apply,
    decode,
)

VEHICLE = (1, 1)
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
HOLD = 0x03040000  # PX4 AUTO.LOITER (px4-offboard facts)
HOSTILE = (math.nan, math.inf, -math.inf, 1.0e30, -1.0e30)
LPN_FIELDS = ("x", "y", "z", "vx", "vy", "vz")
ATT_FIELDS = ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")


def wire(msg: Any, src: tuple[int, int] = VEHICLE) -> Any:
    """``msg`` as a receiver sees it: packed by a sender with ``src``, parsed back."""
    sender = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    buf = msg.pack(sender)
    out = mavlink.MAVLink(None).parse_buffer(buf)
    assert out is not None and len(out) == 1
    return out[0]


def lpn(t: int, **kw: float) -> Any:
    v = dict(x=1.0, y=2.0, z=-3.0, vx=0.1, vy=0.2, vz=-0.3) | kw
    return wire(mavlink.MAVLink_local_position_ned_message(t, *(v[f] for f in LPN_FIELDS)))


def att(t: int, **kw: float) -> Any:
    v = dict(roll=0.01, pitch=-0.02, yaw=0.5, rollspeed=0.0, pitchspeed=0.0, yawspeed=0.1) | kw
    return wire(mavlink.MAVLink_attitude_message(t, *(v[f] for f in ATT_FIELDS)))


def heartbeat(base_mode: int = ARMED, custom_mode: int = HOLD, autopilot: int = 12) -> Any:
    return wire(
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, autopilot, base_mode, custom_mode, 4, 3
        )
    )


def feed(state: TelemetryState, *msgs: Any, now: float = 10.0) -> TelemetryState:
    for m in msgs:
        dec = decode(m, state, now)
        if dec is not None:
            state = apply(state, dec.changes)
    return state


@pytest.fixture
def flying() -> TelemetryState:
    """Connected to an armed PX4 with a valid state at t = 1000 ms."""
    return feed(TelemetryState(), heartbeat(), lpn(1000), att(1000))


def test_table_covers_the_decoded_types():
    assert set(HANDLERS) == {
        "BAD_DATA",
        "HEARTBEAT",
        "LOCAL_POSITION_NED",
        "ATTITUDE",
        "EXTENDED_SYS_STATE",
        "SYS_STATUS",
        "COMMAND_ACK",
        "STATUSTEXT",
        "PARAM_VALUE",
    }
    # other types are only logged
    vfr = wire(mavlink.MAVLink_vfr_hud_message(1.0, 2.0, 90, 50, 3.0, 0.5))
    assert decode(vfr, TelemetryState(), 1.0) is None


def test_heartbeat_connects_and_names_the_px4_mode():
    dec = decode(heartbeat(), TelemetryState(), 5.0)
    assert dec is not None and dec.connected_to == VEHICLE
    s = apply(TelemetryState(), dec.changes)
    assert s.connected and (s.vehicle_sysid, s.vehicle_compid) == VEHICLE
    assert s.armed and s.mode_name == "AUTO.LOITER" and s.autopilot_name == "PX4"
    assert s.heartbeat_wall == 5.0 and s.heartbeats == 1
    assert [k for k, _m, _d in dec.events] == ["connected", "mode"]
    assert dec.events[1][1] == "mode AUTO.LOITER"  # the first mode: no "None ->"
    # mode and arming changes are events
    dec2 = decode(heartbeat(base_mode=0, custom_mode=0x00060000), s, 6.0)
    assert dec2 is not None
    kinds = {k: m for k, m, _d in dec2.events}
    assert kinds["mode"] == "mode AUTO.LOITER -> OFFBOARD" and "disarmed" in kinds


def test_mode_name_goes_through_the_autopilot_registry():
    # ArduPilot (autopilot 3): its custom_mode is the Copter mode number (ArduCopter mode.h:
    # 4 GUIDED, 17 BRAKE), never named with PX4's table
    s = feed(TelemetryState(), heartbeat(custom_mode=4, autopilot=3))
    assert s.autopilot_name == "ArduPilot" and s.mode_name == "GUIDED"
    s = feed(s, heartbeat(custom_mode=17, autopilot=3))
    assert s.mode_name == "BRAKE"
    # an autopilot without a module: the raw number
    s = feed(TelemetryState(), heartbeat(custom_mode=4, autopilot=4))
    assert s.mode_name == "custom 4"
    assert TelemetryState().mode_name == "UNKNOWN"


def test_param_value_is_decoded_by_name():
    msg = wire(mavlink.MAVLink_param_value_message(b"GUID_TIMEOUT", 1.0, 9, 1200, 17))
    dec = decode(msg, TelemetryState(), 1.0)
    assert dec is not None and dec.param == ("GUID_TIMEOUT", 1.0)
    bad = wire(mavlink.MAVLink_param_value_message(b"X", float("nan"), 9, 1, 0))
    assert decode(bad, TelemetryState(), 1.0) is None


def test_other_ground_stations_and_systems_are_ignored(flying):
    gcs_hb = wire(
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
        ),
        src=(255, 190),
    )
    assert decode(gcs_hb, flying, 11.0) is None
    other = wire(mavlink.MAVLink_local_position_ned_message(2000, 9, 9, 9, 0, 0, 0), src=(2, 1))
    assert decode(other, flying, 11.0) is None
    other_comp = wire(
        mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3), src=(1, 2)
    )  # a second autopilot component of the same system
    assert decode(other_comp, flying, 11.0) is None


def test_state_in_wire_frames_and_enu_conversion(flying):
    s = flying
    assert s.pos_ned == pytest.approx((1.0, 2.0, -3.0))
    assert s.vel_ned == pytest.approx((0.1, 0.2, -0.3))
    assert s.yaw_ned == pytest.approx(0.5) and s.yawspeed_ned == pytest.approx(0.1)
    assert (s.lpn_time_ms, s.att_time_ms, s.vehicle_time_ms) == (1000, 1000, 1000)
    x = s.state_enu()
    np.testing.assert_allclose(x[0:3], [2.0, 1.0, 3.0], atol=1e-6)  # NED -> ENU
    assert x[3] == pytest.approx(math.pi / 2 - 0.5)  # CW from north -> CCW from east
    assert x[7] == pytest.approx(-0.1)


def test_sys_status_extended_state_statustext_and_ack(flying):
    ss = wire(mavlink.MAVLink_sys_status_message(7, 7, 5, 500, 12600, -1, 80, 0, 0, 0, 0, 0, 0))
    s = feed(flying, ss)
    assert s.battery_voltage_v == pytest.approx(12.6) and s.battery_remaining_pct == 80
    assert not s.sensors_healthy  # sensor 0x2 present and enabled, not healthy
    ess = wire(mavlink.MAVLink_extended_sys_state_message(0, mavlink.MAV_LANDED_STATE_IN_AIR))
    dec = decode(ess, s, 12.0)
    assert dec is not None and dec.events[0][0] == "landed_state"
    assert apply(s, dec.changes).landed_state_name == "IN_AIR"
    txt = wire(mavlink.MAVLink_statustext_message(4, b"Preflight Fail: baro", 0, 0))
    dec = decode(txt, s, 12.0)
    assert dec is not None and dec.statustext == (4, "Preflight Fail: baro")
    ack = wire(mavlink.MAVLink_command_ack_message(511, 0, 0, 0, 255, 190))
    dec = decode(ack, s, 12.5)
    assert dec is not None and dec.ack is not None
    assert (dec.ack.command, dec.ack.result, dec.ack.target_system) == (511, 0, 255)
    assert dec.ack.wall == 12.5 and dec.changes == {}


def test_bad_signature_frames_are_counted():
    class Bad:
        reason = "Invalid signature"

        def get_type(self) -> str:
            return "BAD_DATA"

    dec = decode(Bad(), TelemetryState(), 1.0)
    assert dec is not None and dec.changes == {"bad_signatures": 1}


def _unchanged_but_counted(before: TelemetryState, after: TelemetryState, n: int) -> None:
    for f in ("pos_ned", "vel_ned", "yaw_ned", "yawspeed_ned", "roll", "pitch"):
        assert getattr(after, f) == getattr(before, f), f
    for f in ("lpn_time_ms", "att_time_ms", "lpn_wall", "att_wall", "vehicle_time_ms"):
        assert getattr(after, f) == getattr(before, f), f
    assert after.invalid_count == before.invalid_count + n


@pytest.mark.parametrize("value", HOSTILE)
@pytest.mark.parametrize("name", LPN_FIELDS)
def test_hostile_local_position_is_not_applied(flying, name, value):
    msg = lpn(2000, **{name: value})
    dec = decode(msg, flying, 20.0)
    assert dec is not None and dec.invalid is not None
    assert dec.invalid.startswith(f"LOCAL_POSITION_NED: {name} = ")
    assert dec.events == []
    after = apply(flying, dec.changes)
    _unchanged_but_counted(flying, after, 1)
    assert after.invalid_reason == dec.invalid and after.invalid_wall == 20.0
    x = after.state_enu()
    assert np.all(np.isfinite(x))
    # the state is not refreshed: its age grows with time (stale rule of the safety monitor)
    assert after.state_age(20.0)[1] == pytest.approx(20.0 - 10.0)


@pytest.mark.parametrize("value", HOSTILE)
@pytest.mark.parametrize("name", ATT_FIELDS)
def test_hostile_attitude_is_not_applied(flying, name, value):
    dec = decode(att(2000, **{name: value}), flying, 20.0)
    assert dec is not None and dec.invalid is not None
    assert dec.invalid.startswith(f"ATTITUDE: {name} = ")
    after = apply(flying, dec.changes)
    _unchanged_but_counted(flying, after, 1)
    assert np.all(np.isfinite(after.state_enu()))


@pytest.mark.parametrize(
    ("make", "name", "bound"),
    [
        (lpn, "x", MAX_POSITION_M),
        (lpn, "z", MAX_POSITION_M),
        (lpn, "vy", MAX_VELOCITY_MPS),
        (att, "yaw", MAX_ANGLE_RAD),
        (att, "yawspeed", MAX_RATE_RAD_S),
    ],
)
def test_bounds_are_absurd_not_merely_large(flying, make, name, bound):
    inside = feed(flying, make(2000, **{name: -0.99 * bound}))
    assert inside.invalid_count == 0
    outside = feed(flying, make(2000, **{name: 1.01 * bound}))
    assert outside.invalid_count == 1


def test_time_going_backwards_is_not_applied(flying):
    s = feed(flying, lpn(900, x=50.0))
    assert s.invalid_count == 1 and "went backwards (900 < 1000 ms)" in s.invalid_reason
    assert s.pos_ned[0] == 1.0
    s = feed(s, att(999, yaw=1.0))
    assert s.invalid_count == 2 and s.yaw_ned == pytest.approx(0.5)
    # same time again is not backwards; later times apply
    s = feed(s, lpn(1000, x=5.0), att(1200, yaw=1.0), lpn(1200, x=6.0))
    assert s.invalid_count == 2 and s.pos_ned[0] == 6.0 and s.yaw_ned == pytest.approx(1.0)
    assert s.vehicle_time_ms == 1200
    # armed: even a large step back is not a reboot
    s = feed(s, lpn(10, x=7.0))
    assert s.invalid_count == 3 and s.pos_ned[0] == 6.0


def test_a_reboot_on_the_ground_restarts_the_time_base():
    s = feed(TelemetryState(), heartbeat(base_mode=0), lpn(60_000), att(60_000))
    dec = decode(lpn(100, x=4.0), s, 20.0)
    assert dec is not None and dec.invalid is None
    assert [k for k, _m, _d in dec.events] == ["vehicle_reboot"]
    s = apply(s, dec.changes)
    s = feed(s, att(110, yaw=0.2))
    assert (s.lpn_time_ms, s.att_time_ms, s.vehicle_time_ms) == (100, 110, 110)
    assert s.pos_ned[0] == 4.0 and s.invalid_count == 0
    # a small step back on the ground is not a reboot
    assert feed(s, lpn(50)).invalid_count == 1


finite_or_hostile = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.sampled_from(HOSTILE),
)


@settings(max_examples=300, deadline=None)
@given(
    kind=st.sampled_from(["LPN", "ATT"]),
    values=st.lists(finite_or_hostile, min_size=6, max_size=6),
    t=st.integers(min_value=0, max_value=2**32 - 1),
    armed=st.booleans(),
)
def test_any_state_message_leaves_a_finite_state(kind, values, t, armed):
    base = TelemetryState()
    s = feed(base, heartbeat(base_mode=ARMED if armed else 0), lpn(1000), att(1000))
    names = LPN_FIELDS if kind == "LPN" else ATT_FIELDS
    msg = (lpn if kind == "LPN" else att)(t, **dict(zip(names, values, strict=True)))
    after = feed(s, msg)
    x = after.state_enu()  # never raises
    assert np.all(np.isfinite(x))
    assert all(math.isfinite(v) for v in (*after.pos_ned, *after.vel_ned, after.yaw_ned))
    bounds = (
        (MAX_POSITION_M,) * 3 + (MAX_VELOCITY_MPS,) * 3
        if kind == "LPN"
        else (MAX_ANGLE_RAD,) * 3 + (MAX_RATE_RAD_S,) * 3
    )
    # wire floats are float32: compare what the receiver actually got
    got = [float(getattr(msg, n)) for n in names]
    sane = all(math.isfinite(v) and abs(v) <= b for v, b in zip(got, bounds, strict=True))
    backwards = t < 1000 and (armed or 1000 - t <= 5000)
    assert after.invalid_count == (0 if sane and not backwards else 1)
