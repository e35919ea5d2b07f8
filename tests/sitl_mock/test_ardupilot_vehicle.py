"""The ArduCopter vehicle rules of the mock, stepped directly in simulated time (no sockets).

Each test checks one ArduCopter behaviour (see /work/shared/notes and sitl_mock.ardupilot's
docstring) against the plant's own state: positions and velocities from the integrated model,
not from the code under test's bookkeeping.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import frames
from controller.model import QuadModel
from mavcommon import ardupilot as ap
from sitl_mock import vehicle as V
from sitl_mock.ardupilot import PARAM_DEFS_ARDUPILOT, ArduPilotDialect, CopterVehicle
from sitl_mock.params import ParamStore

PREARM_S = 2.0
MASK_VEL_YAWRATE = 1479  # 0x05C7
MASK_POS = 0x0DF8  # position only (vel, acc, yaw, yaw rate ignored)


def make(prearm_s: float = PREARM_S, heading_ned_deg: float = 0.0) -> CopterVehicle:
    params = ParamStore(PARAM_DEFS_ARDUPILOT)
    v = CopterVehicle(QuadModel(), params, V.PlantOptions(), 250.0, prearm_s)
    v.x[3] = frames.yaw_ned_to_enu(math.radians(heading_ned_deg))
    v.hold_yaw = float(v.x[3])
    return v


def run(v: CopterVehicle, seconds: float) -> None:
    for _ in range(int(round(seconds / v.physics_dt))):
        v.step()


def texts(v: CopterVehicle) -> list[str]:
    out = [t for _, t in v.events]
    v.events.clear()
    return out


def airborne(v: CopterVehicle, alt: float = 2.0) -> None:
    """Past prearm, GUIDED, armed, NAV_TAKEOFF to ``alt`` m and settled there."""
    run(v, max(v.prearm_s - v.t, 0.0) + 0.1)
    assert v.set_copter_mode(ap.GUIDED)[0] == V.ACCEPTED
    assert v.arm()[0] == V.ACCEPTED
    assert v.takeoff(alt)[0] == V.ACCEPTED
    run(v, 6.0)
    assert abs(v.height - alt) < 0.1


def speed(v: CopterVehicle) -> float:
    _, vel, _, _ = frames.state_to_ned(v.x)
    return float(np.linalg.norm(vel))


def test_boots_in_stabilize_and_refuses_arming_and_guided_before_prearm() -> None:
    v = make()
    assert v.mode == ap.STABILIZE and not v.ekf_ready
    result, _ = v.arm()
    assert result == V.FAILED and not v.armed
    assert any(t.startswith("PreArm: ") for t in texts(v))
    result, _, changed = v.set_copter_mode(ap.GUIDED)
    assert result == V.FAILED and not changed and v.mode == ap.STABILIZE
    assert "Mode change to GUIDED failed: requires position" in texts(v)
    run(v, PREARM_S + 0.1)
    assert v.ekf_ready
    assert v.set_copter_mode(ap.GUIDED)[0] == V.ACCEPTED
    assert v.arm()[0] == V.ACCEPTED and v.armed


def test_arming_allowed_in_stabilize_loiter_guided_not_in_land_rtl_brake() -> None:
    for mode, ok in ((ap.STABILIZE, True), (ap.LOITER, True), (ap.GUIDED, True),
                     (ap.LAND, False), (ap.RTL, False), (ap.BRAKE, False)):
        v = make()
        run(v, PREARM_S + 0.1)
        assert v.set_copter_mode(mode)[0] == V.ACCEPTED
        result, _ = v.arm()
        assert (result == V.ACCEPTED) == ok, ap.copter_mode_name(mode)
        if not ok:
            assert "Arm: Mode not armable" in texts(v)


def test_unknown_and_unsupported_modes_fail() -> None:
    v = make()
    run(v, PREARM_S + 0.1)
    assert v.set_copter_mode(8)[0] == V.FAILED  # no mode 8 in ArduCopter
    assert v.set_copter_mode(ap.AUTO)[0] == V.FAILED
    assert v.mode == ap.STABILIZE


def test_velocity_setpoints_do_nothing_on_the_ground_then_takeoff_climbs() -> None:
    v = make()
    run(v, PREARM_S + 0.1)
    v.set_copter_mode(ap.GUIDED)
    v.arm()
    for _ in range(20):  # 2 s of "climb at 1 m/s" at 10 Hz
        sp, _ = v.offer_setpoint(ap.FRAME_BODY_NED, MASK_VEL_YAWRATE, (0, 0, 0), (1, 0, -1), 0, 0)
        assert sp is not None
        run(v, 0.1)
    assert v.height == 0.0 and np.allclose(v.x[0:2], 0.0)
    assert v.landed_state() == V.ON_GROUND
    assert v.takeoff(2.0)[0] == V.ACCEPTED
    run(v, 0.5)
    assert v.landed_state() == V.TAKEOFF and v.height > 0.1
    run(v, 6.0)
    assert abs(v.height - 2.0) < 0.1 and v.landed_state() == V.IN_AIR
    assert v.mode == ap.GUIDED


def test_takeoff_refused_unless_armed_guided_and_landed() -> None:
    v = make()
    run(v, PREARM_S + 0.1)
    v.set_copter_mode(ap.GUIDED)
    assert v.takeoff(2.0)[0] == V.FAILED  # disarmed
    v.set_copter_mode(ap.LOITER)
    v.arm()
    assert v.takeoff(2.0)[0] == V.FAILED  # not GUIDED
    v.set_copter_mode(ap.GUIDED)
    assert v.takeoff(float("nan"))[0] == V.FAILED
    assert v.takeoff(2.0)[0] == V.ACCEPTED
    run(v, 6.0)
    assert v.takeoff(5.0)[0] == V.FAILED  # already flying


def test_no_takeoff_disarms_after_disarm_delay() -> None:
    v = make()
    run(v, PREARM_S + 0.1)
    v.set_copter_mode(ap.GUIDED)
    v.arm()
    t_arm = v.t
    delay = float(v.params["DISARM_DELAY"])
    assert delay == 10  # ArduCopter's AUTO_DISARMING_DELAY
    while v.armed and v.t - t_arm < delay + 2:
        v.step()
    assert not v.armed
    assert delay - 0.05 <= v.t - t_arm <= delay + 0.1


def test_body_frames_rotate_by_heading_only() -> None:
    # heading east (NED yaw 90 deg): body forward = NED +y (east)
    for frame in (ap.FRAME_BODY_NED, ap.FRAME_BODY_OFFSET_NED):
        v = make(heading_ned_deg=90.0)
        airborne(v)
        p0, _, _, _ = frames.state_to_ned(v.x)
        for _ in range(50):  # 1 m/s forward for 5 s at 10 Hz
            v.offer_setpoint(frame, MASK_VEL_YAWRATE, (0, 0, 0), (1.0, 0, 0), 0, 0)
            run(v, 0.1)
        p1, _, _, _ = frames.state_to_ned(v.x)
        d = p1 - p0
        assert 4.0 < d[1] < 5.0  # about 4.5 m with the 0.5 s velocity lag
        assert abs(d[0]) < 0.05 and abs(d[2]) < 0.05


def test_local_ned_velocity_and_offset_position_targets() -> None:
    v = make(heading_ned_deg=90.0)
    airborne(v)
    for _ in range(30):  # LOCAL_NED north 1 m/s for 3 s
        v.offer_setpoint(ap.FRAME_LOCAL_NED, MASK_VEL_YAWRATE, (0, 0, 0), (1.0, 0, 0), 0, 0)
        run(v, 0.1)
    p0, _, _, _ = frames.state_to_ned(v.x)
    assert p0[0] > 2.0 and abs(p0[1]) < 0.05
    # LOCAL_OFFSET_NED position: 3 m east of where it is now, held
    v.offer_setpoint(ap.FRAME_LOCAL_OFFSET_NED, MASK_POS, (0.0, 3.0, 0.0), (0, 0, 0), 0, 0)
    run(v, 10.0)
    p1, _, _, _ = frames.state_to_ned(v.x)
    assert abs(p1[1] - (p0[1] + 3.0)) < 0.1 and abs(p1[0] - p0[0]) < 0.3
    assert v.guided_timeouts == []  # a position target does not time out


@pytest.mark.parametrize("bad", [
    {"frame": 0},  # MAV_FRAME_GLOBAL
    {"frame": 12},  # MAV_FRAME_BODY_FRD: not one of GUIDED's frames
    {"vel": (float("nan"), 0.0, 0.0)},
    {"vel": (150.0, 0.0, 0.0)},  # absurd: above 100 m/s
    {"mask": 0x0FFF},  # nothing to serve
    {"mask": 0x0E3F},  # acceleration only
])
def test_invalid_setpoint_stops_and_holds_in_guided(bad: dict) -> None:
    v = make()
    airborne(v)
    for _ in range(20):
        v.offer_setpoint(ap.FRAME_BODY_NED, MASK_VEL_YAWRATE, (0, 0, 0), (0.8, 0, 0), 0, 0)
        run(v, 0.1)
    assert speed(v) > 0.7  # flying (u_max is 1 m/s)
    sp, _ = v.offer_setpoint(bad.get("frame", ap.FRAME_BODY_NED), bad.get("mask", 1479),
                             (0, 0, 0), bad.get("vel", (0.8, 0, 0)), 0, 0)
    assert sp is None
    p_stop, _, _, _ = frames.state_to_ned(v.x)
    run(v, 5.0)
    p_end, _, _, _ = frames.state_to_ned(v.x)
    assert speed(v) < 0.05  # stopped (not still flying the last velocity)
    assert np.linalg.norm(p_end - p_stop) < 0.05  # and holding where it was told to stop
    assert v.mode == ap.GUIDED and v.armed
    assert sum(v.guided_stops.values()) == 1


def test_setpoints_ignored_outside_guided() -> None:
    v = make()
    airborne(v)
    assert v.set_copter_mode(ap.LOITER)[0] == V.ACCEPTED
    p0, _, _, _ = frames.state_to_ned(v.x)
    for _ in range(20):
        sp, _ = v.offer_setpoint(ap.FRAME_BODY_NED, MASK_VEL_YAWRATE, (0, 0, 0), (2, 0, 0), 0, 0)
        assert sp is None
        run(v, 0.1)
    p1, _, _, _ = frames.state_to_ned(v.x)
    assert np.linalg.norm(p1 - p0) < 0.02 and v.ignored_not_guided == 20
    assert v.guided_stops == {}


@pytest.mark.parametrize("guid_timeout", [3.0, 1.0])
def test_guid_timeout_keeps_last_velocity_then_hovers_silently(guid_timeout: float) -> None:
    v = make()
    v.params.set("GUID_TIMEOUT", guid_timeout)
    airborne(v)
    for _ in range(30):
        v.offer_setpoint(ap.FRAME_BODY_NED, MASK_VEL_YAWRATE, (0, 0, 0), (1.0, 0, 0), 0, 0)
        run(v, 0.1)
    texts(v)
    t_last = v.last_setpoint_t
    assert t_last is not None
    modes_before = v.counters.mode_changes
    run(v, guid_timeout - 0.1)
    assert speed(v) > 0.95  # still flying the last velocity
    run(v, 3.0)
    assert speed(v) < 0.05  # then the target became zero: hovering
    assert v.mode == ap.GUIDED and v.counters.mode_changes == modes_before
    assert texts(v) == []  # no STATUSTEXT
    assert len(v.guided_timeouts) == 1
    assert abs(v.guided_timeouts[0] - (t_last + guid_timeout)) < 0.01


def test_brake_stops_at_once_and_loiter_holds() -> None:
    v = make()
    airborne(v)
    for _ in range(20):
        v.offer_setpoint(ap.FRAME_BODY_NED, MASK_VEL_YAWRATE, (0, 0, 0), (2.0, 0, 0), 0, 0)
        run(v, 0.1)
    assert v.set_copter_mode(ap.BRAKE)[0] == V.ACCEPTED
    p_b, _, _, _ = frames.state_to_ned(v.x)
    run(v, 4.0)
    p1, _, _, _ = frames.state_to_ned(v.x)
    assert speed(v) < 0.05 and np.linalg.norm(p1 - p_b) < 0.05
    assert v.set_copter_mode(ap.LOITER)[0] == V.ACCEPTED
    run(v, 5.0)
    p2, _, _, _ = frames.state_to_ned(v.x)
    assert np.linalg.norm(p2 - p1) < 0.02


def test_land_from_2m_touches_down_then_disarms() -> None:
    v = make()
    airborne(v, 2.0)
    assert v.set_copter_mode(ap.LAND)[0] == V.ACCEPTED
    t0 = v.t
    run(v, 1.0)
    assert v.landed_state() == V.LANDING
    assert v.disarm()[0] == V.FAILED and v.armed  # not landed: refused
    while v.height > 0.0 and v.t - t0 < 10:
        v.step()
    touchdown = v.t - t0
    assert 4.0 < touchdown < 4.8  # 2 m at LAND_SPEED 0.5 m/s + the plant's lag
    while v.armed and v.t - t0 < 12:
        v.step()
    assert not v.armed
    after = v.t - t0 - touchdown
    expected = 1.0 + float(v.params["MOT_SPOOL_TIME"])  # land detector + spool-down
    assert abs(after - expected) < 0.05
    assert v.landed_state() == V.ON_GROUND


def test_disarm_delay_after_touchdown_in_guided() -> None:
    v = make()
    v.params.set("DISARM_DELAY", 2)
    airborne(v, 1.0)
    while v.height > 0.0:
        v.offer_setpoint(ap.FRAME_LOCAL_NED, MASK_VEL_YAWRATE, (0, 0, 0), (0, 0, 0.5), 0, 0)
        run(v, 0.1)
    t_td = v.t
    while v.armed and v.t - t_td < 10:
        v.offer_setpoint(ap.FRAME_LOCAL_NED, MASK_VEL_YAWRATE, (0, 0, 0), (0, 0, 0.5), 0, 0)
        run(v, 0.1)
    assert not v.armed
    assert abs((v.t - t_td) - (1.0 + 2.0)) < 0.2  # land detector 1 s + DISARM_DELAY 2 s


def test_dialect_wire_identity() -> None:
    d = ArduPilotDialect(prearm_s=0.0)
    params = ParamStore(d.param_defs)
    v = d.make_vehicle(QuadModel(), params, V.PlantOptions(), 250.0)
    assert d.heartbeat(v) == (0x51, ap.STABILIZE, 3)
    v.step()
    assert d.do_set_mode(v, 1, ap.GUIDED, 0)[0] == V.ACCEPTED
    assert d.heartbeat(v)[:2] == (0x59, ap.GUIDED)
    assert v.arm()[0] == V.ACCEPTED
    assert d.heartbeat(v) == (0xD9, ap.GUIDED, 4)
    d.set_mode_message(v, 1, ap.LOITER)
    assert d.heartbeat(v)[:2] == (0xD9, ap.LOITER) and d.mode_name(v) == "LOITER"
    # parameters: C-cast on the wire (10 stays 10.0), not PX4's bytewise int
    dd = params.definition("DISARM_DELAY")
    assert d.encode_param(dd, 10) == (10.0, 2)  # INT8, as ArduCopter sends it
    assert d.decode_param(dd, 4.0, 4) == 4.0


def test_rtl_climbs_returns_home_and_lands() -> None:
    v = make()
    v.params.set("RTL_ALT", 300.0)  # cm
    airborne(v, 2.0)
    v.offer_setpoint(ap.FRAME_LOCAL_OFFSET_NED, MASK_POS, (4.0, 3.0, 0.0), (0, 0, 0), 0, 0)
    run(v, 10.0)
    assert math.hypot(v.x[0], v.x[1]) == pytest.approx(5.0, abs=0.1)
    assert v.set_copter_mode(ap.RTL)[0] == V.ACCEPTED
    peak = 0.0
    for _ in range(int(40 / 0.1)):
        run(v, 0.1)
        peak = max(peak, v.height)
        if not v.armed:
            break
    assert not v.armed and v.height == 0.0
    assert peak == pytest.approx(3.0, abs=0.1)  # climbed to RTL_ALT first
    assert math.hypot(v.x[0], v.x[1]) < 0.5  # and landed at home


def test_umax_witness_clamps_and_counts_as_on_px4() -> None:
    v = make()
    airborne(v)
    for _ in range(30):  # 2 m/s forward asked, u_max 1 m/s
        sp, _ = v.offer_setpoint(ap.FRAME_BODY_NED, MASK_VEL_YAWRATE, (0, 0, 0), (2.0, 0, 0),
                                 0, 0)
        assert sp is not None and sp.clamped
        run(v, 0.1)
    assert v.counters.umax_violations == 30
    assert v.counters.umax_violations_axis == [30, 0, 0, 0]
    assert v.counters.umax_worst_excess[0] == pytest.approx(1.0, abs=1e-6)
    assert speed(v) == pytest.approx(1.0, abs=0.01)  # the plant flew the clamped command
    assert any("u_max exceeded" in t for t in texts(v))
