"""Bad input for sitl-mock over loopback: random bytes, bit-flipped and truncated frames,
unknown message ids, commands for other systems and a command flood, for a bounded time.
The process must survive, act on none of it, count it, and keep serving."""

from __future__ import annotations

import json
import random
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.testing import MavClient, running_mock

pytestmark = [pytest.mark.integration, pytest.mark.slow]

FUZZ_SECONDS = 5.0


def _valid_frames(sender: mavlink.MAVLink) -> list[bytes]:
    """A handful of valid frames addressed to system 1 (the seeds for mutation)."""
    msgs = [
        sender.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),
        sender.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0),
        sender.set_position_target_local_ned_encode(
            0, 1, 1, 8, 0x05C7, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0),
        sender.param_set_encode(1, 1, b"COM_OF_LOSS_T", 5.0, 9),
        sender.param_request_list_encode(1, 1),
        sender.heartbeat_encode(6, 8, 0, 0, 4, 3),
    ]
    frames = []
    for m in msgs:
        frames.append(bytes(m.pack(sender)))
        sender.seq = (sender.seq + 1) % 256
    return frames


def _unknown_msgid_frame(rng: random.Random, msg_id: int) -> bytes:
    """A well-formed MAVLink 2 frame for a message id the dialect does not know."""
    payload = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
    header = bytes([0xFD, len(payload), 0, 0, rng.randrange(256), 200, 1,
                    msg_id & 0xFF, (msg_id >> 8) & 0xFF, (msg_id >> 16) & 0xFF])
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(bytes([0]))
    return header + payload + bytes([crc.crc & 0xFF, crc.crc >> 8])


def _mutations(rng: random.Random, seeds: list[bytes], sender_other: mavlink.MAVLink):
    kinds = ["random", "bitflip", "truncate", "unknown", "other_system", "concat"]
    while True:
        kind = rng.choice(kinds)
        if kind == "random":
            yield kind, bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        elif kind == "bitflip":
            f = bytearray(rng.choice(seeds))
            # 1-3 distinct bit positions (a repeated position would undo the flip)
            for pos in rng.sample(range(len(f) * 8), rng.randrange(1, 4)):
                f[pos // 8] ^= 1 << (pos % 8)
            yield kind, bytes(f)
        elif kind == "truncate":
            f = rng.choice(seeds)
            yield kind, f[: rng.randrange(1, len(f))]
        elif kind == "unknown":
            yield kind, _unknown_msgid_frame(rng, rng.choice([7, 999, 12345, 0xFFFFFF, 60000]))
        elif kind == "other_system":
            m = sender_other.command_long_encode(7, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
            yield kind, bytes(m.pack(sender_other))
        else:
            yield kind, b"".join(rng.choice(seeds)[: rng.randrange(4, 30)] for _ in range(5))


def round_trip(c: MavClient) -> None:
    """REQUEST_MESSAGE(AUTOPILOT_VERSION) -> ACK + AUTOPILOT_VERSION, retried like a ground
    station does (a backlog of fuzz/flood datagrams may still be queued in the mock's socket
    and cost the rate limiter's tokens)."""
    for _attempt in range(10):
        try:
            ack = c.command(512, 148, timeout=1.0)
        except AssertionError:
            continue
        assert ack.result == 0
        c.wait("AUTOPILOT_VERSION", timeout=3)
        return
    raise AssertionError("the mock answers no command any more")


def test_fuzz_survives_and_keeps_serving(tmp_path):
    rng = random.Random(1234)
    with running_mock(speed=2, log=str(tmp_path), param=["COM_DISARM_PRFLT=-1"]) as mock:
        with MavClient(mock.gcs_url) as c:
            c.wait_heartbeat(10)
            # arm first so that an accidentally applied disarm/mode would be visible
            assert c.command(400, 1).result == 0
            sender = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
            other = mavlink.MAVLink(None, srcSystem=201, srcComponent=1)
            seeds = _valid_frames(sender)
            # fuzz the GCS link from the client's own socket (so the mock keeps replying to
            # it) and the API link from a separate socket
            sock, addr = c.conn.port, ("127.0.0.1", mock.gcs_listen_port)
            api_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            api_sock.bind(("127.0.0.1", 0))
            api_addr = ("127.0.0.1", mock.api_listen_port)
            counts: dict[str, int] = {}
            gen = _mutations(rng, seeds, other)
            end = time.monotonic() + FUZZ_SECONDS
            sent = 0
            while time.monotonic() < end:
                kind, data = next(gen)
                if sent % 3:
                    sock.sendto(data, addr)
                else:
                    api_sock.sendto(data, api_addr)
                counts[kind] = counts.get(kind, 0) + 1
                sent += 1
                if sent % 10 == 0:  # ~3000 datagrams/s: a hard but bounded input rate
                    c.drain(0.0)
                    time.sleep(0.003)
                    while True:  # the API link answers the fuzzer: discard that
                        api_sock.setblocking(False)
                        try:
                            api_sock.recv(65535)
                        except BlockingIOError:
                            break
            api_sock.close()
            # a command round trip: the mock has worked through the fuzz backlog
            round_trip(c)
            # command flood: 3000 valid commands (unsupported id) as fast as possible
            flood = sender.command_long_encode(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0)
            for _ in range(3000):
                sock.sendto(bytes(flood.pack(sender)), addr)
                sender.seq = (sender.seq + 1) % 256
            assert mock.alive()
            # still serving: heartbeats and a real command with its ACK
            c.drain(0.5)
            c.send_heartbeat()
            c.wait_heartbeat(5)
            round_trip(c)
            # nothing acted on: the bit-flipped force-disarm / OFFBOARD / foreign-system
            # disarm did not happen, and still armed in Hold
            c.wait("HEARTBEAT", lambda m: m.autopilot == 12, 3)
            hb = c.latest["HEARTBEAT"]
            assert hb.base_mode & 0x80, f"fuzz input disarmed the vehicle: {c.statustexts}"
        assert mock.stop() == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    rej = summary["rejected"]
    assert rej.get("other_target", 0) > 0  # (the kernel may drop some of the burst)
    assert rej.get("unknown_msgid", 0) > 0
    assert rej.get("bad_crc", 0) > 0 and rej.get("bad_prefix", 0) > 0
    assert rej.get("truncated_frames", 0) > 0
    assert rej.get("unsupported_command", 0) + rej.get("command_flood", 0) > 100
    assert rej.get("handler_errors", 0) == 0
    assert summary["arms"] == 1 and summary["disarms"] == 0
