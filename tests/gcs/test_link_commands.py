"""COMMAND_ACK matching (gcs.link.commands): the AckBook rule without sockets, then concurrent
callers of a real VehicleLink against a pymavlink peer over 127.0.0.1 that holds its answers
until both commands arrived (the case the old clear-on-send, command-id-only matching got
wrong: both callers took the first ACK).
"""

from __future__ import annotations

import os
import threading
import time
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from gcs.link import VehicleLink  # noqa: E402
from gcs.link.commands import Ack, AckBook  # noqa: E402
from sitl_mock.testing import held_udp_port  # noqa: E402

mavlink = mavutil.mavlink
OURS = (255, 190)
CMD = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
ACCEPTED, DENIED, IN_PROGRESS = (
    mavlink.MAV_RESULT_ACCEPTED,
    mavlink.MAV_RESULT_DENIED,
    mavlink.MAV_RESULT_IN_PROGRESS,
)


def ack(result: int, wall: float, command: int = CMD, target: tuple[int, int] = OURS) -> Ack:
    return Ack(command, result, target[0], target[1], wall)


# ---------------------------------------------------------------- AckBook, no sockets
def test_final_acks_go_to_claims_in_send_order():
    book = AckBook(*OURS)
    a = book.claim(CMD, now=1.0)
    b = book.claim(CMD, now=1.1)
    assert book.deliver(ack(DENIED, 1.2)) is a
    assert book.deliver(ack(ACCEPTED, 1.3)) is b
    assert (a.final, b.final) == (DENIED, ACCEPTED)
    assert book.deliver(ack(ACCEPTED, 1.4)) is None  # a duplicate nobody is owed


def test_acks_for_another_gcs_or_command_are_not_taken():
    book = AckBook(*OURS)
    c = book.claim(CMD, now=1.0)
    assert book.deliver(ack(ACCEPTED, 1.1, target=(254, 190))) is None
    assert book.deliver(ack(ACCEPTED, 1.1, target=(255, 1))) is None
    assert book.deliver(ack(ACCEPTED, 1.1, command=400)) is None
    assert c.final is None and c.results == []
    # 0 = target not set by the sender (MAVLink 1 peers): accepted
    assert book.deliver(ack(DENIED, 1.2, target=(0, 0))) is c


def test_an_ack_received_before_the_send_is_not_taken():
    book = AckBook(*OURS)
    c = book.claim(CMD, now=5.0)
    assert book.deliver(ack(ACCEPTED, 4.9)) is None
    assert c.final is None


def test_in_progress_is_shown_to_every_owed_claim_and_the_final_to_one():
    book = AckBook(*OURS)
    a = book.claim(CMD, now=1.0)
    b = book.claim(CMD, now=1.1)
    book.deliver(ack(IN_PROGRESS, 1.2))
    assert a.results == [IN_PROGRESS] and b.results == [IN_PROGRESS]
    book.deliver(ack(ACCEPTED, 1.3))
    assert a.final == ACCEPTED and b.final is None


def test_a_released_claim_still_waiting_for_its_final_absorbs_it():
    book = AckBook(*OURS)
    a = book.claim(CMD, now=1.0)
    book.deliver(ack(IN_PROGRESS, 1.1))
    book.release(a, hold_s=2.0, now=1.2)  # caller returned IN_PROGRESS
    b = book.claim(CMD, now=1.3)
    assert book.deliver(ack(ACCEPTED, 1.4)) is a  # a's late final, not b's
    assert book.pending() == 1  # a is gone once its final came; b waits
    assert book.deliver(ack(DENIED, 1.5)) is b
    # a hold expires
    c = book.claim(CMD, now=10.0, hold_s=1.0)
    d = book.claim(CMD, now=12.0)
    assert book.deliver(ack(ACCEPTED, 12.1)) is d and c.final is None


# ---------------------------------------------------------------- over loopback UDP

class HoldingPeer:
    """PX4-like peer: heartbeats; buffers COMMAND_LONGs until ``batch`` arrived, then answers
    each in order (DENIED when param1 is in ``deny``), first sending ``foreign`` ACKs addressed
    to another ground station (system 254)."""

    def __init__(self, port: int, batch: int, deny: set[float], foreign: int = 0) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=1, source_component=1, dialect="common"
        )
        self.batch, self.deny, self.foreign = batch, deny, foreign
        self.commands: list[Any] = []
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        pending: list[Any] = []
        last_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last_hb > 0.1:
                self.conn.mav.heartbeat_send(2, 12, 0, 0x03040000, 3)
                last_hb = now
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                time.sleep(0.002)
                continue
            if msg.get_type() != "COMMAND_LONG":
                continue
            with self._lock:
                self.commands.append(msg)
            pending.append(msg)
            if len(pending) < self.batch:
                continue
            for m in pending:
                for _ in range(self.foreign):
                    self.conn.mav.command_ack_send(m.command, ACCEPTED, 0, 0, 254, 190)
                r = DENIED if m.param1 in self.deny else ACCEPTED
                self.conn.mav.command_ack_send(
                    m.command, r, 0, 0, m.get_srcSystem(), m.get_srcComponent()
                )
            pending = []

    def n_commands(self) -> int:
        with self._lock:
            return len(self.commands)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2)
        self.conn.close()


@pytest.fixture
def link_port():
    port = held_udp_port()
    link = VehicleLink(f"udpin:127.0.0.1:{port}")
    link.start()
    yield link, port
    link.close()


def test_concurrent_callers_of_one_command_each_get_their_own_ack(link_port):
    link, port = link_port
    peer = HoldingPeer(port, batch=2, deny={30.0})
    try:
        link.wait_heartbeat(5.0)
        results: dict[str, Any] = {}

        def call(name: str, msg_id: float) -> None:
            results[name] = link.command_long(CMD, (msg_id, 20000.0), timeout_wall_s=3.0, retries=0)

        ta = threading.Thread(target=call, args=("attitude", 30.0))
        ta.start()
        deadline = time.monotonic() + 5
        while peer.n_commands() < 1 and time.monotonic() < deadline:
            time.sleep(0.005)
        tb = threading.Thread(target=call, args=("position", 32.0))
        tb.start()
        ta.join(10)
        tb.join(10)
        # the peer answered msg 30 DENIED, then msg 32 ACCEPTED, in the order received
        assert [m.param1 for m in peer.commands] == [30.0, 32.0]
        assert results["attitude"].result_name == "DENIED"
        assert results["position"].result_name == "ACCEPTED"
        assert results["attitude"].acks == (DENIED,) and results["position"].acks == (ACCEPTED,)
    finally:
        peer.close()


def test_an_ack_addressed_to_another_ground_station_is_not_ours(link_port):
    link, port = link_port
    peer = HoldingPeer(port, batch=1, deny={30.0}, foreign=2)
    try:
        link.wait_heartbeat(5.0)
        res = link.command_long(CMD, (30.0, 20000.0), timeout_wall_s=2.0, retries=0)
        assert res.result_name == "DENIED" and res.acks == (DENIED,)
    finally:
        peer.close()


def test_a_nowait_send_keeps_its_ack_from_a_later_call(link_port):
    link, port = link_port
    peer = HoldingPeer(port, batch=2, deny={30.0})
    try:
        link.wait_heartbeat(5.0)
        assert link.send_command_nowait(CMD, (30.0, 20000.0))  # will be DENIED
        deadline = time.monotonic() + 5
        while peer.n_commands() < 1 and time.monotonic() < deadline:
            time.sleep(0.005)
        res = link.command_long(CMD, (32.0, 20000.0), timeout_wall_s=3.0, retries=0)
        assert res.result_name == "ACCEPTED"
    finally:
        peer.close()
