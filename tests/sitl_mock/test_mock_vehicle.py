"""The mock's vehicle in-process (no sockets): ground contact, auto modes, frames, wind, params.

Expectations are hand-worked from the first-order model and PX4's conventions."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from controller.model import QuadModel
from sitl_mock import vehicle as V
from sitl_mock.params import (
    PARAM_DEFS,
    ParamError,
    ParamStore,
    decode_wire,
    encode_wire,
)


def make(**plant) -> V.Vehicle:
    return V.Vehicle(QuadModel(), ParamStore(), V.PlantOptions(**plant))


def run(v: V.Vehicle, seconds: float, check=None) -> None:
    for _ in range(int(round(seconds / v.physics_dt))):
        v.step()
        if check is not None:
            check(v)


def stream(v: V.Vehicle, seconds: float, frame: int, vel, yaw_rate: float = 0.0) -> None:
    """Offer a velocity setpoint at 50 Hz (simulated) while stepping."""
    n = int(round(seconds * 50))
    for _ in range(n):
        sp, why = v.offer_setpoint(frame, 0x05C7, (0, 0, 0), vel, 0.0, yaw_rate)
        assert sp is not None, why
        run(v, 0.02)


def test_takeoff_hold_forced_disarm_falls_to_ground_without_sinking():
    v = make()
    v.params.set("MIS_TAKEOFF_ALT", 2.0)
    assert v.arm() == (V.ACCEPTED, "")
    assert v.takeoff(None)[0] == V.ACCEPTED
    assert v.landed_state() == V.TAKEOFF
    run(v, 15.0, lambda s: s.x[2] >= 0.0 or pytest.fail("below ground"))
    assert v.mode == V.MODE_HOLD and v.landed_state() == V.IN_AIR
    assert v.x[2] == pytest.approx(2.0, abs=0.02)
    assert v.disarm()[0] == V.DENIED and v.armed
    assert v.disarm(force=True)[0] == V.ACCEPTED
    run(v, 5.0, lambda s: s.x[2] >= 0.0 or pytest.fail("sank below ground"))
    assert v.x[2] == 0.0 and v.landed_state() == V.ON_GROUND
    assert np.all(v.x[4:8] == 0.0)


def test_takeoff_ramp_slows_an_offboard_liftoff():
    # PX4 MPC_TKO_RAMP_T = 3 s: climbing from the ground at a 1 m/s command ramps up
    climbs = {}
    for ramp in (0.0, 3.0):
        v = make()
        v.params.set("MPC_TKO_RAMP_T", ramp)
        stream(v, 1.0, V.MAV_FRAME_BODY_NED, (0, 0, -1.0))
        assert v.set_mode(V.MAIN_OFFBOARD, 0)[0] == V.ACCEPTED
        assert v.arm()[0] == V.ACCEPTED
        stream(v, 3.0, V.MAV_FRAME_BODY_NED, (0, 0, -1.0))
        climbs[ramp] = v.x[2]
    # no ramp: 1 * (3 - tau (1 - e^{-3/tau})), tau = 1/3 s
    assert climbs[0.0] == pytest.approx(3 - (1 / 3) * (1 - math.exp(-9)), abs=0.02)
    assert climbs[3.0] < 0.6 * climbs[0.0]


def test_body_ned_setpoint_is_rotated_by_heading_only():
    # facing north (ENU yaw +90 deg): BODY_NED forward 1 m/s -> world ENU +y (north);
    # right 1 m/s -> ENU +x (east); down 0.5 -> ENU -z; CW yaw rate 0.3 -> psi decreases
    v = make()
    v.x[3] = math.pi / 2
    v.x[2] = 5.0
    v.hold_yaw = v.x[3]
    v.hold_target = v.x[0:3].copy()  # start hovering at 5 m
    v.arm()
    stream(v, 1.0, V.MAV_FRAME_BODY_NED, (1.0, 0.0, 0.0))
    v.set_mode(V.MAIN_OFFBOARD, 0)
    x0 = v.x.copy()
    stream(v, 4.0, V.MAV_FRAME_BODY_NED, (1.0, 1.0, 0.5))
    d = v.x[0:3] - x0[0:3]
    assert d[1] == pytest.approx(4 - 0.5 * (1 - math.exp(-8)), abs=0.01)  # north
    assert d[0] == pytest.approx(4 - 0.5 * (1 - math.exp(-8)), abs=0.01)  # east
    assert d[2] == pytest.approx(-(0.5 * (4 - (1 / 3) * (1 - math.exp(-12)))), abs=0.01)
    psi0 = v.x[3]
    stream(v, 2.0, V.MAV_FRAME_BODY_NED, (0.0, 0.0, 0.0), yaw_rate=0.3)
    turned = psi0 - v.x[3]
    assert turned == pytest.approx(0.3 * (2 - 0.2 * (1 - math.exp(-10))), abs=0.01)


def test_unsupported_frames_masks_and_nan_change_nothing():
    v = make()
    good, _ = v.offer_setpoint(8, 0x05C7, (0, 0, 0), (0.2, 0, 0), 0.0, 0.0)
    assert good is not None
    for frame, mask, vel in ((9, 0x05C7, (1, 0, 0)), (12, 0x05C7, (1, 0, 0)),
                             (8, 0x0C07, (1, 0, 0)), (1, 0x05C3, (1, 0, 0)),
                             (8, 0x05C7, (math.nan, 0, 0)), (8, 0x07C7 | 0x200, (1, 0, 0))):
        sp, why = v.offer_setpoint(frame, mask, (0, 0, 0), vel, 0.0, 0.0)
        assert sp is None and why
        assert v.setpoint is good
    assert sum(v.counters.setpoints_rejected.values()) == 6


def test_wind_offsets_the_steady_velocity_by_the_wind():
    v = make(wind_enu=np.array([0.3, -0.2, 0.0]))
    v.x[2] = 5.0
    v.hold_target = v.x[0:3].copy()
    v.arm()
    stream(v, 1.0, V.MAV_FRAME_LOCAL_NED, (0.0, 0.0, 0.0))
    v.set_mode(V.MAIN_OFFBOARD, 0)
    stream(v, 6.0, V.MAV_FRAME_LOCAL_NED, (0.0, 0.0, 0.0))
    # facing east: body forward = ENU x, left = ENU y
    assert v.x[4] == pytest.approx(0.3, abs=1e-3) and v.x[5] == pytest.approx(-0.2, abs=1e-3)


def test_umax_clamp_and_count():
    v = make()
    sp, _ = v.offer_setpoint(8, 0x05C7, (0, 0, 0), (2.0, 0.0, -0.5), 0.0, -1.5)
    # FRD (2, 0, -0.5, -1.5 CW) -> FLU (2, 0, 0.5, 1.5 CCW); u_max 1 on every axis
    assert sp.clamped and sp.u_flu == pytest.approx([1.0, 0.0, 0.5, 1.0])
    assert v.counters.umax_violations_axis == [1, 0, 0, 1]
    assert any("u_max exceeded (fwd,yaw)" in t for _, t in v.events)


def test_params_wire_encoding_is_px4_bytewise_for_ints():
    store = ParamStore()
    names = [d.name for d in PARAM_DEFS]
    assert len(names) == len(set(names)) and all(len(n) <= 16 for n in names)
    d = store.definition("NAV_DLL_ACT")
    wire, ptype = encode_wire(d, 3)
    assert ptype == 6 and struct.pack("<f", wire) == struct.pack("<i", 3)
    assert decode_wire(d, wire, 6) == 3.0
    df = store.definition("COM_OF_LOSS_T")
    assert encode_wire(df, 1.5) == (1.5, 9)
    with pytest.raises(ParamError, match="out of range"):
        store.set("COM_OBL_RC_ACT", 42)
    with pytest.raises(ParamError, match="unknown parameter"):
        store.definition("NOPE")
