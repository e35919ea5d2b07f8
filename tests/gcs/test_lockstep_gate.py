"""The lockstep link's tlog gate (gcs.link.lockstep.LockstepClock.caused): which received
frames belong to the flight. A frame counts only while a grant after the first awaits its
reply, and a wall-timed notice of the mock never counts (both races seen on a loaded
machine: docs/lockstep.md)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

import sitl_mock.lockstep as mock_ls
from gcs.link.lockstep import NOTICE_PREFIX, LockstepClock

MAV = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def _statustext(text: str) -> mavlink.MAVLink_statustext_message:
    return MAV.statustext_encode(mavlink.MAV_SEVERITY_WARNING, text.encode())


def _clock() -> tuple[LockstepClock, list[int]]:
    sent: list[int] = []
    clock = LockstepClock(lambda seq, _name, _ms: sent.append(seq) or True, lambda: None,
                          dead_wall_s=2.0)
    return clock, sent


def test_nothing_before_the_first_reply_and_no_notice_ever_counts() -> None:
    clock, sent = _clock()
    hb = MAV.heartbeat_encode(2, 3, 0, 0, 3)
    assert not clock.caused(hb)  # no grant yet: the advertisement's HEARTBEAT
    seq = clock.send(0.0)
    assert sent == [seq] == [1]
    assert not clock.caused(hb)  # awaiting the first reply: an advertisement may be in flight
    clock.on_reply(1, 0.0, 0.0)
    assert not clock.caused(hb)  # between grants
    seq = clock.send(20.0)
    assert clock.caused(hb) and clock.caused(_statustext("Takeoff"))
    assert not clock.caused(_statustext(NOTICE_PREFIX + "no tick for 5 s; world held"))
    clock.on_reply(seq, 20.0, 0.0)
    assert not clock.caused(hb)


def test_the_mock_s_notices_carry_the_prefix_the_station_knows() -> None:
    assert mock_ls.NOTICE_PREFIX == NOTICE_PREFIX
