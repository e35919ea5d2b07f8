"""The mock's lockstep wire helpers (sitl_mock.lockstep): a station's datagram carries a
period's frames and its grant together; the grant passes the fault injection, the rest not."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as m

from sitl_mock.lockstep import split_clock_frames

MAV = m.MAVLink(None, 255, 190)
HB = m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(MAV)
SP = m.MAVLink_set_position_target_local_ned_message(
    10, 1, 1, 8, 1479, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0.1).pack(MAV)
GRANT = m.MAVLink_named_value_int_message(7, b"LOCKSTEP", 1234).pack(MAV)


def test_a_periods_frames_and_its_grant_are_told_apart():
    rest, clock = split_clock_frames(HB + SP + GRANT)
    assert rest == HB + SP and clock == GRANT
    assert split_clock_frames(GRANT) == (b"", GRANT)
    assert split_clock_frames(HB + SP) == (HB + SP, b"")


def test_what_is_not_a_frame_stays_the_vehicles_to_judge():
    junk = b"\x00\x01\x02garbage"
    assert split_clock_frames(SP + junk) == (SP + junk, b"")
    assert split_clock_frames(junk + GRANT) == (junk + GRANT, b"")  # no boundary: not a grant
    truncated = GRANT[:-3]
    rest, clock = split_clock_frames(HB + truncated)
    assert rest == HB and clock == truncated  # the parser will reject the short frame
