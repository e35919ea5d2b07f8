"""The mock's mission store, message by message (no sockets): every ACK path of upload,
download and clear on the PX4 and ArduPilot dialects, the re-requests and timeouts, the legacy
float forms, MISSION_CURRENT, and how a failed upload leaves (or, on ArduPilot's mission,
does not leave) the stored list."""

from __future__ import annotations

import math
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.mission_rules import (
    ARDUPILOT_RULES,
    PX4_RULES,
    MissionItem,
    MissionType,
    Result,
    check_item,
    fence_consistent,
)
from sitl_mock.mission_store import MissionStore

HOME = (47.397742, 8.545594, 488.0)
MIS, FEN, RAL = MissionType.MISSION, MissionType.FENCE, MissionType.RALLY


class FakeLink:
    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


class Harness:
    """A store with a fake link; :meth:`send` passes a GCS message through the wire format
    (so its header names the sender), ``out`` collects what the vehicle sent."""

    def __init__(self, rules: Any) -> None:
        self.link = FakeLink()
        self.out: list[Any] = []
        self.texts: list[str] = []
        self.store = MissionStore(rules, lambda _l, m: self.out.append(m),
                                  lambda _s, t: self.texts.append(t), lambda: HOME,
                                  lambda: [self.link])
        self.gcs = {sid: mavlink.MAVLink(None, srcSystem=sid, srcComponent=190)
                    for sid in (255, 200)}
        self._parser = mavlink.MAVLink(None)

    def send(self, build: str, *args: Any, sysid: int = 255, **kw: Any) -> list[Any]:
        gcs = self.gcs[sysid]
        msg = getattr(gcs, build + "_encode")(*args, **kw)
        parsed = self._parser.decode(bytearray(msg.pack(gcs)))
        n = len(self.out)
        assert self.store.handle(self.link, parsed)
        return self.out[n:]

    def tick(self, t: float) -> list[Any]:
        n = len(self.out)
        self.store.tick(t)
        return [m for m in self.out[n:] if m.get_type() != "MISSION_CURRENT"]


def wp(seq: int, lat: float = 47.3978, lon: float = 8.5457, alt: float = 5.0,
       mtype: int = 0, cmd: int = 16, frame: int = 6, p1: float = 0.0) -> tuple:
    return (1, 1, seq, frame, cmd, 0, 1, p1, 0.0, 0.0, 0.0, int(lat * 1e7), int(lon * 1e7), alt,
            mtype)


def only(msgs: list[Any], kind: str) -> Any:
    assert [m.get_type() for m in msgs] == [kind], [str(m) for m in msgs]
    return msgs[0]


def upload(h: Harness, items: list[tuple], mtype: int = 0) -> Any:
    """A whole upload in the INT form; the last vehicle message (the ACK)."""
    first = h.send("mission_count", 1, 1, len(items), mtype)
    assert first[0].get_type().startswith("MISSION_REQUEST")
    last = first
    for it in items:
        last = h.send("mission_item_int", *it)
    return only(last, "MISSION_ACK")


def download(h: Harness, mtype: int = 0) -> list[Any]:
    count = only(h.send("mission_request_list", 1, 1, mtype), "MISSION_COUNT")
    got = [only(h.send("mission_request_int", 1, 1, i, mtype), "MISSION_ITEM_INT")
           for i in range(count.count)]
    h.send("mission_ack", 1, 1, 0, mtype)
    return got


@pytest.fixture(params=["px4", "ardupilot"])
def h(request: pytest.FixtureRequest) -> Harness:
    return Harness(PX4_RULES if request.param == "px4" else ARDUPILOT_RULES)


# ------------------------------------------------------------------ round trips
def test_upload_then_download_round_trip_each_type(h: Harness) -> None:
    mission = [wp(0, frame=3 if h.store.rules.home_is_item_zero else 6), wp(1), wp(2, cmd=21)]
    fence = [wp(i, 47.397 + 0.001 * i, 8.545 + 0.001 * (i % 2), 0.0, 1, 5001, 5, 3.0)
             for i in range(3)] + [wp(3, mtype=1, cmd=5004, frame=5, p1=7.5)]
    rally = [wp(0, mtype=2, cmd=5100, frame=3, alt=12.0), wp(1, 47.3981, mtype=2, cmd=5100,
                                                               frame=3, alt=8.0)]
    for items, t in ((mission, 0), (fence, 1), (rally, 2)):
        ack = upload(h, items, t)
        assert (ack.type, ack.mission_type, ack.target_system) == (0, t, 255)
        back = download(h, t)
        assert len(back) == len(items)
        for sent, got in zip(items, back, strict=True):
            assert got.command == sent[4] and got.param1 == sent[7]
            if t == 0 and got.seq == 0 and h.store.rules.home_is_item_zero:
                # ArduPilot: item 0 reads back as home, in frame 0, AMSL
                assert (got.x, got.y, got.z, got.frame) == (
                    round(HOME[0] * 1e7), round(HOME[1] * 1e7), HOME[2], 0)
                continue
            assert (got.x, got.y) == (sent[11], sent[12])
            assert got.mission_type == t
    assert {k: len(v) for k, v in h.store.items.items()} == {MIS: 3, FEN: 4, RAL: 2}


def test_frames_read_back_by_dialect() -> None:
    px4, ap = Harness(PX4_RULES), Harness(ARDUPILOT_RULES)
    for x in (px4, ap):
        upload(x, [wp(0, frame=3), wp(1, frame=0, alt=495.0)])
    assert [m.frame for m in download(px4)] == [6, 5]  # PX4 int mode: _INT frames
    assert [m.frame for m in download(ap)] == [0, 0]  # item 0 is home (absolute)
    upload(ap, [wp(0, frame=0), wp(1, frame=6)])
    assert [m.frame for m in download(ap)] == [0, 3]  # ArduPilot folds the _INT frames
    upload(ap, [wp(0, mtype=1, cmd=5003, frame=3, alt=30.0, p1=20.0)], 1)
    fence = download(ap, 1)[0]
    assert (fence.frame, fence.z) == (0, 0.0)  # ArduPilot keeps no fence altitude


def test_ardupilot_home_is_readable_with_an_empty_mission() -> None:
    h = Harness(ARDUPILOT_RULES)
    assert only(h.send("mission_request_list", 1, 1, 0), "MISSION_COUNT").count == 0
    home = only(h.send("mission_request_int", 1, 1, 0, 0), "MISSION_ITEM_INT")
    assert (home.x, home.command) == (round(HOME[0] * 1e7), 16)


# ------------------------------------------------------------------ request forms
def test_px4_asks_with_mission_request_until_the_gcs_uses_int() -> None:
    h = Harness(PX4_RULES)
    assert only(h.send("mission_count", 1, 1, 2, 0), "MISSION_REQUEST").seq == 0
    assert only(h.send("mission_item_int", *wp(0)), "MISSION_REQUEST_INT").seq == 1
    only(h.send("mission_item_int", *wp(1)), "MISSION_ACK")
    # sticky: the next upload starts with MISSION_REQUEST_INT
    only(h.send("mission_count", 1, 1, 1, 0), "MISSION_REQUEST_INT")


def test_ardupilot_always_asks_with_mission_request() -> None:
    h = Harness(ARDUPILOT_RULES)
    only(h.send("mission_count", 1, 1, 2, 0), "MISSION_REQUEST")
    only(h.send("mission_item_int", *wp(0)), "MISSION_REQUEST")


def test_legacy_float_item_and_request(h: Harness) -> None:
    h.send("mission_count", 1, 1, 1, 0)
    ack = only(h.send("mission_item", 1, 1, 0, 3, 16, 0, 1, 2.0, 0, 0, 0, 47.3979, 8.5458, 6.0,
                      0), "MISSION_ACK")
    assert ack.type == Result.ACCEPTED
    stored = h.store.items[MIS][0]
    # float32 degrees: a few decimetres (the reason MISSION_ITEM_INT exists)
    assert stored.x == pytest.approx(473979000, abs=40) and stored.y == pytest.approx(
        85458000, abs=40)
    h.send("mission_request_list", 1, 1, 0)
    item = only(h.send("mission_request", 1, 1, 0, 0), "MISSION_ITEM")
    if not h.store.rules.home_is_item_zero:
        assert item.x == pytest.approx(47.3979, abs=1e-6) and item.frame == 3
        assert item.param1 == 2.0


# ------------------------------------------------------------------ upload refusals
def test_no_space(h: Harness) -> None:
    for t in (MIS, FEN, RAL):
        n = h.store.rules.max_items[t] + 1
        ack = only(h.send("mission_count", 1, 1, n, int(t)), "MISSION_ACK")
        assert (ack.type, ack.mission_type) == (Result.NO_SPACE, t)


def test_count_zero_clears(h: Harness) -> None:
    upload(h, [wp(0), wp(1)])
    ack = only(h.send("mission_count", 1, 1, 0, 0), "MISSION_ACK")
    assert ack.type == Result.ACCEPTED and h.store.items[MIS] == []


def test_unsupported_frame_and_command() -> None:
    for rules in (PX4_RULES, ARDUPILOT_RULES):
        h = Harness(rules)
        h.send("mission_count", 1, 1, 1, 0)
        ack = only(h.send("mission_item_int", *wp(0, frame=1)), "MISSION_ACK")  # LOCAL_NED
        assert ack.type == Result.UNSUPPORTED_FRAME
        h.send("mission_count", 1, 1, 1, 0)
        ack = only(h.send("mission_item_int", *wp(0, cmd=12345)), "MISSION_ACK")
        assert ack.type == Result.UNSUPPORTED
        assert not h.store.transfers


def test_px4_refuses_fence_items_in_a_mission_and_short_polygons() -> None:
    h = Harness(PX4_RULES)
    h.send("mission_count", 1, 1, 1, 0)
    assert only(h.send("mission_item_int", *wp(0, cmd=5100)), "MISSION_ACK").type == Result.ERROR
    h.send("mission_count", 1, 1, 1, 1)
    ack = only(h.send("mission_item_int", *wp(0, mtype=1, cmd=5001, p1=2.0)), "MISSION_ACK")
    assert ack.type == Result.ERROR


def test_px4_item_checks() -> None:
    px4 = PX4_RULES
    # PX4 takes a rally point in any global frame, and NaN params (it stores floats)
    assert check_item(px4, RAL, MissionItem(5100, 0, (0, 0, 0, 0), 1, 1, 10.0),
                      True) == Result.ACCEPTED
    assert check_item(px4, MIS, MissionItem(16, 3, (math.nan, 0, 0, 0), 1, 1, 5.0),
                      True) == Result.ACCEPTED
    # the _INT frames only in an _INT message
    assert check_item(px4, MIS, MissionItem(16, 6, (0, 0, 0, 0), 1, 1, 5.0),
                      False) == Result.UNSUPPORTED_FRAME
    assert check_item(px4, MIS, MissionItem(178, 3, (0, 0, 0, 0), 0, 0, 0.0),
                      True) == Result.UNSUPPORTED  # a DO item in a global frame


def test_ardupilot_item_checks() -> None:
    assert check_item(ARDUPILOT_RULES, MIS, MissionItem(5100, 3, (0, 0, 0, 0), 1, 1, 5.0),
                      True) == Result.UNSUPPORTED  # a rally point in the mission
    ap = ARDUPILOT_RULES
    rally = MissionItem(5100, 0, (0, 0, 0, 0), 473977420, 85455940, 10.0)
    assert check_item(ap, RAL, rally, True) == Result.UNSUPPORTED_FRAME  # rally: relative only
    assert check_item(ap, RAL, MissionItem(5100, 3, (0, 0, 0, 0), 0, 0, 40000.0),
                      True) == Result.INVALID_PARAM7
    nan = MissionItem(16, 3, (math.nan, 0, 0, 0), 1, 1, 5.0)
    assert check_item(ap, MIS, nan, True) == Result.INVALID_PARAM1
    assert check_item(ap, MIS, MissionItem(16, 3, (0, 0, 0, math.nan), 1, 1, 5.0),
                      True) == Result.ACCEPTED
    assert check_item(ap, FEN, MissionItem(5001, 0, (math.inf, 0, 0, 0), 1, 1, 0.0),
                      True) == Result.INVALID_PARAM1
    assert check_item(ap, FEN, MissionItem(16, 0, (0, 0, 0, 0), 1, 1, 0.0),
                      True) == Result.UNSUPPORTED


def test_ardupilot_fence_is_checked_when_complete() -> None:
    v = [MissionItem(5001, 0, (3.0, 0, 0, 0), i, i, 0.0) for i in range(3)]
    assert fence_consistent(v)
    assert not fence_consistent(v[:2])  # a polygon of 3 with 2 vertices
    h = Harness(ARDUPILOT_RULES)
    upload(h, [wp(0, mtype=1, cmd=5003, frame=5, p1=9.0)], 1)
    before = list(h.store.items[FEN])
    ack = upload(h, [wp(0, mtype=1, cmd=5001, frame=5, p1=3.0),
                     wp(1, mtype=1, cmd=5001, frame=5, p1=3.0)], 1)
    assert ack.type == Result.ERROR
    assert h.store.items[FEN] == before  # the fence is staged: untouched


def test_failed_upload_leaves_px4_store_but_truncates_ardupilot_mission() -> None:
    for rules in (PX4_RULES, ARDUPILOT_RULES):
        h = Harness(rules)
        upload(h, [wp(0, frame=3), wp(1), wp(2)])
        old = list(h.store.items[MIS])
        h.send("mission_count", 1, 1, 2, 0)
        h.send("mission_item_int", *wp(0, 47.4, frame=3))
        ack = only(h.send("mission_item_int", *wp(1, cmd=12345)), "MISSION_ACK")
        assert ack.type == Result.UNSUPPORTED
        stored = h.store.items[MIS]
        if rules is PX4_RULES:
            assert stored == old  # the upload went to the other slot: the old mission, whole
        else:  # truncated to the new count at MISSION_COUNT, item 0 rewritten: a mix
            assert len(stored) == 2 and stored[0].x == int(47.4 * 1e7) and stored[1] == old[1]


def test_wrong_sequence(h: Harness) -> None:
    h.send("mission_count", 1, 1, 2, 0)
    got = h.send("mission_item_int", *wp(1))
    if h.store.rules.px4:
        assert got == []  # PX4 ignores it and keeps waiting for item 0
    else:
        assert only(got, "MISSION_ACK").type == Result.INVALID_SEQUENCE
    only(h.send("mission_item_int", *wp(0)), h.store.transfers[MIS] and (
        "MISSION_REQUEST_INT" if h.store.rules.px4 else "MISSION_REQUEST"))


def test_mission_type_mismatch_px4() -> None:
    h = Harness(PX4_RULES)
    h.send("mission_count", 1, 1, 1, 0)
    assert only(h.send("mission_item_int", *wp(0, mtype=2, cmd=5100)),
                "MISSION_ACK").type == Result.ERROR
    assert MIS in h.store.transfers  # PX4 stays in the transfer


def test_another_gcs_during_an_upload() -> None:
    px4, ap = Harness(PX4_RULES), Harness(ARDUPILOT_RULES)
    for x in (px4, ap):
        x.send("mission_count", 1, 1, 2, 0)
    assert only(px4.send("mission_count", 1, 1, 1, 0, sysid=200), "MISSION_ACK").type == \
        Result.ERROR
    assert only(ap.send("mission_count", 1, 1, 1, 0, sysid=200), "MISSION_ACK").type == \
        Result.DENIED
    assert px4.send("mission_item_int", *wp(0), sysid=200) == []  # partner mismatch: text only
    assert "REJ. MIS ITEM: partner id mismatch" in px4.texts
    assert only(ap.send("mission_item_int", *wp(0), sysid=200), "MISSION_ACK").type == \
        Result.DENIED
    # a download while uploading: ArduPilot DENIED, PX4 ignores it with a text
    assert only(ap.send("mission_request_list", 1, 1, 0), "MISSION_ACK").type == Result.DENIED
    assert only(ap.send("mission_request_int", 1, 1, 0, 0), "MISSION_ACK").type == Result.DENIED
    assert px4.send("mission_request_list", 1, 1, 0) == []
    assert "Mission download request ignored, already active" in px4.texts


def test_px4_repeated_count_before_the_first_item_re_requests() -> None:
    h = Harness(PX4_RULES)
    h.send("mission_count", 1, 1, 2, 0)
    assert only(h.send("mission_count", 1, 1, 2, 0), "MISSION_REQUEST").seq == 0
    h.send("mission_item_int", *wp(0))
    assert only(h.send("mission_count", 1, 1, 2, 0), "MISSION_ACK").type == Result.ERROR
    assert "WPM: REJ. CMD: Busy" in h.texts


def test_ardupilot_same_gcs_restarts_its_upload() -> None:
    h = Harness(ARDUPILOT_RULES)
    h.send("mission_count", 1, 1, 3, 0)
    h.send("mission_item_int", *wp(0))
    assert only(h.send("mission_count", 1, 1, 1, 0), "MISSION_REQUEST").seq == 0
    assert only(h.send("mission_item_int", *wp(0)), "MISSION_ACK").type == Result.ACCEPTED


def test_item_after_the_end() -> None:
    px4, ap = Harness(PX4_RULES), Harness(ARDUPILOT_RULES)
    for x in (px4, ap):
        upload(x, [wp(0), wp(1)])
    # PX4: the repeated last item (its ACK was lost) is acknowledged again
    assert only(px4.send("mission_item_int", *wp(1)), "MISSION_ACK").type == Result.ACCEPTED
    assert only(px4.send("mission_item_int", *wp(0)), "MISSION_ACK").type == Result.ERROR
    assert only(ap.send("mission_item_int", *wp(1)), "MISSION_ACK").type == Result.ERROR


# ------------------------------------------------------------------ download refusals
def test_download_out_of_range(h: Harness) -> None:
    upload(h, [wp(0), wp(1)])
    h.send("mission_request_list", 1, 1, 0)
    got = h.send("mission_request_int", 1, 1, 5, 0)
    ack = [m for m in got if m.get_type() == "MISSION_ACK"][0]
    if h.store.rules.px4:
        assert ack.type == Result.ERROR and not h.store.transfers
    else:  # ArduPilot also re-sends the count
        assert ack.type == Result.INVALID_SEQUENCE
        assert [m.get_type() for m in got] == ["MISSION_COUNT", "MISSION_ACK"]


def test_px4_download_repeats_and_ignores() -> None:
    h = Harness(PX4_RULES)
    upload(h, [wp(0), wp(1)])
    assert h.send("mission_request_int", 1, 1, 0, 0) == []  # no transfer: silently ignored
    h.send("mission_request_list", 1, 1, 0)
    only(h.send("mission_request_int", 1, 1, 0, 0), "MISSION_ITEM_INT")
    only(h.send("mission_request_int", 1, 1, 0, 0), "MISSION_ITEM_INT")  # again: resent
    assert h.send("mission_request_int", 1, 1, 1, 2) == []  # another type: ignored
    only(h.send("mission_request_int", 1, 1, 1, 0), "MISSION_ITEM_INT")
    h.send("mission_ack", 1, 1, 0, 0)
    assert not h.store.transfers


def test_unknown_mission_type() -> None:
    px4, ap = Harness(PX4_RULES), Harness(ARDUPILOT_RULES)
    assert only(ap.send("mission_count", 1, 1, 1, 7), "MISSION_ACK").type == Result.UNSUPPORTED
    assert only(ap.send("mission_request_list", 1, 1, 7), "MISSION_ACK").type == \
        Result.UNSUPPORTED
    assert only(px4.send("mission_count", 1, 1, 1, 7), "MISSION_ACK").type == Result.NO_SPACE
    assert only(px4.send("mission_request_list", 1, 1, 7), "MISSION_COUNT").count == 0


# ------------------------------------------------------------------ clear
def test_clear_all(h: Harness) -> None:
    upload(h, [wp(0)])
    upload(h, [wp(0, mtype=2, cmd=5100, frame=3)], 2)
    ack = only(h.send("mission_clear_all", 1, 1, 2), "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (Result.ACCEPTED, 2)
    assert h.store.items[RAL] == [] and len(h.store.items[MIS]) == 1
    ack = only(h.send("mission_clear_all", 1, 1, 255), "MISSION_ACK")
    assert ack.type == Result.ACCEPTED and all(v == [] for v in h.store.items.values())


def test_clear_while_busy() -> None:
    px4, ap = Harness(PX4_RULES), Harness(ARDUPILOT_RULES)
    for x in (px4, ap):
        x.send("mission_count", 1, 1, 2, 0)
    assert px4.send("mission_clear_all", 1, 1, 0) == []
    assert "WPM: IGN CLEAR CMD: Busy" in px4.texts
    assert only(ap.send("mission_clear_all", 1, 1, 0, sysid=200), "MISSION_ACK").type == \
        Result.DENIED
    assert only(ap.send("mission_clear_all", 1, 1, 0), "MISSION_ACK").type == Result.ACCEPTED
    assert not ap.store.transfers  # its own GCS cancelled the upload by clearing


# ------------------------------------------------------------------ timers
def test_re_requests_and_timeouts() -> None:
    px4, ap = Harness(PX4_RULES), Harness(ARDUPILOT_RULES)
    for x in (px4, ap):
        x.store.tick(10.0)
        x.send("mission_count", 1, 1, 2, 0)
    assert px4.tick(10.2) == []
    assert only(px4.tick(10.3), "MISSION_REQUEST").seq == 0  # after 0.25 s
    assert ap.tick(10.9) == []
    assert only(ap.tick(11.1), "MISSION_REQUEST").seq == 0  # after 1 s
    t = 10.3
    while MIS in px4.store.transfers:
        t += 0.1
        px4.tick(t)
    assert t == pytest.approx(15.1, abs=0.3) and "Operation timeout" in px4.texts
    got: list[Any] = []
    t = 11.1
    while MIS in ap.store.transfers:
        t += 0.1
        got += ap.tick(t)
    ack = got[-1]
    assert ack.get_type() == "MISSION_ACK" and ack.type == Result.OPERATION_CANCELLED
    assert t == pytest.approx(18.1, abs=0.3) and "Mission upload timeout" in ap.texts


def test_px4_download_times_out_without_the_gcs_ack() -> None:
    h = Harness(PX4_RULES)
    h.send("mission_request_list", 1, 1, 0)
    assert h.store.transfers
    h.tick(5.1)
    assert not h.store.transfers and "Operation timeout" in h.texts


def test_px4_gcs_asks_for_the_float_form() -> None:
    h = Harness(PX4_RULES)
    h.send("mission_item_int", *wp(0))  # int mode on (and refused: no transfer)
    only(h.send("mission_count", 1, 1, 1, 0), "MISSION_REQUEST_INT")
    only(h.send("mission_ack", 1, 1, int(Result.UNSUPPORTED), 0), "MISSION_REQUEST")


def test_mission_current_and_set_current(h: Harness) -> None:
    h.store.tick(0.0)
    cur = [m for m in h.out if m.get_type() == "MISSION_CURRENT"][-1]
    assert cur.total == (0xFFFF if h.store.rules.px4 else 0)
    upload(h, [wp(0), wp(1), wp(2)])
    h.send("mission_set_current", 1, 1, 2)
    h.store.tick(0.5)
    cur = [m for m in h.out if m.get_type() == "MISSION_CURRENT"][-1]
    assert (cur.seq, cur.total) == (2, 3)
    assert h.send("mission_set_current", 1, 1, 9) == []
    assert "WPM: WP CURR CMD: Not in list" in h.texts
