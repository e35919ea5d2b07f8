"""gcs.autopilot: the registry and PX4's link-level facts (ArduPilot's are in
test_autopilot_ardupilot.py), checked against PX4's custom-mode encoding (px4_custom_mode.h:
main mode in bits 16-23, sub mode in bits 24-31) and the MAVLink POSITION_TARGET_TYPEMASK /
MAV_FRAME enums."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from gcs.autopilot import ARDUPILOT, PX4, Autopilot, autopilot_for, registered  # noqa: E402


def test_registry_detects_from_heartbeat_autopilot():
    assert autopilot_for(mavlink.MAV_AUTOPILOT_PX4) is PX4
    assert autopilot_for(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA) is ARDUPILOT
    assert autopilot_for(mavlink.MAV_AUTOPILOT_OPENPILOT) is None
    assert autopilot_for(None) is None
    assert registered() == [ARDUPILOT, PX4]  # by MAV_AUTOPILOT id: 3, 12
    with pytest.raises(TypeError):
        Autopilot()  # type: ignore[abstract]


def test_px4_custom_mode_encoding_and_names():
    assert PX4.custom_mode(PX4.external_mode) == 6 << 16  # OFFBOARD
    assert PX4.custom_mode(PX4.hold_mode) == (4 << 16) | (3 << 24)  # AUTO.LOITER
    assert PX4.custom_mode(PX4.land_mode) == (4 << 16) | (6 << 24)  # AUTO.LAND
    assert PX4.mode_name(6 << 16) == "OFFBOARD"
    assert PX4.mode_name((4 << 16) | (3 << 24)) == "AUTO.LOITER"
    assert PX4.mode_name((4 << 16) | (6 << 24)) == "AUTO.LAND"
    # PX4 leaves the low 16 bits unused: they do not change the mode
    assert PX4.in_mode((6 << 16) | 0x1234, PX4.external_mode)
    assert not PX4.in_mode(6 << 16, PX4.hold_mode)
    with pytest.raises(ValueError):
        PX4.custom_mode((4,))


def test_px4_do_set_mode_params():
    # MAV_CMD_DO_SET_MODE: param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 main, param3 sub
    assert PX4.set_mode_params(PX4.hold_mode) == (
        float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
        4.0,
        3.0,
    )


def test_px4_setpoint_is_body_velocity_and_yaw_rate():
    assert PX4.setpoint_frame == mavlink.MAV_FRAME_BODY_NED
    ignored = (
        mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    )
    assert PX4.setpoint_type_mask == ignored == 1479


def test_px4_streams_put_the_state_at_the_requested_rate():
    rates = PX4.telemetry_rates(40.0)
    assert rates[mavlink.MAVLINK_MSG_ID_ATTITUDE] == 40.0
    assert rates[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == 40.0
    # attitude first: each LOCAL_POSITION_NED then pairs with an attitude of the same tick
    keys = list(rates)
    assert keys.index(mavlink.MAVLINK_MSG_ID_ATTITUDE) < keys.index(
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    )
    for mid in (
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    ):
        assert 0 < rates[mid] < 40.0
    # PX4 refuses a HEARTBEAT interval (MAV_RESULT_FAILED, mavlink_receiver.cpp): not asked
    assert mavlink.MAVLINK_MSG_ID_HEARTBEAT not in rates
