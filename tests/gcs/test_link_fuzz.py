"""Hostile vehicle, link side: a real VehicleLink on a loopback UDP port receives > 10^4 frames
from a pymavlink-encoding sender posing as an armed PX4: valid state, valid frames carrying
NaN / +-inf / 1e30 / out-of-bound values or time going backwards, random bytes, truncated and
bit-flipped frames, and other messages with random contents.

Asserted: the receive thread survives with no decoding error, a reader of TelemetryState
never sees a non-finite state or an exception, and the link's ``invalid_count`` and final
state equal what the invalid-telemetry contract gives for the frames the link logged in its
.tlog (read back with pymavlink, classified here from the contract's bounds).
"""

from __future__ import annotations

import math
import os
import random
import socket
import threading
import time
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from gcs.link import VehicleLink  # noqa: E402
from sitl_mock.testing import held_udp_port  # noqa: E402

mavlink = mavutil.mavlink
N_FRAMES = 12_000
SEED = 20261215
ARMED_PX4_HB = dict(
    type=mavlink.MAV_TYPE_QUADROTOR,
    autopilot=mavlink.MAV_AUTOPILOT_PX4,
    base_mode=mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    custom_mode=0x00060000,  # OFFBOARD
    system_status=mavlink.MAV_STATE_ACTIVE,
)
# the contract's bounds (issue 12 item 5): |position| 1e5 m, |velocity| 1e3 m/s, angles
# within 2 pi, body rates within 100 rad/s
BOUNDS = {
    "LOCAL_POSITION_NED": dict(x=1e5, y=1e5, z=1e5, vx=1e3, vy=1e3, vz=1e3),
    "ATTITUDE": dict(
        roll=2 * math.pi,
        pitch=2 * math.pi,
        yaw=2 * math.pi,
        rollspeed=100.0,
        pitchspeed=100.0,
        yawspeed=100.0,
    ),
}
HOSTILE_VALUES = (math.nan, math.inf, -math.inf, 1e30, -1e30, 3.0e38)


class HostileSender:
    """Encodes frames as system 1/1 and sends each as one datagram."""

    def __init__(self, port: int, rng: random.Random) -> None:
        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rng = rng
        self.t_ms = {"LOCAL_POSITION_NED": 1000, "ATTITUDE": 1000}
        self.sent: dict[str, int] = {}

    def send(self, data: bytes, kind: str) -> None:
        self.sent[kind] = self.sent.get(kind, 0) + 1
        self.sock.sendto(data, self.addr)

    def heartbeat(self) -> bytes:
        return mavlink.MAVLink_heartbeat_message(**ARMED_PX4_HB, mavlink_version=3).pack(self.mav)

    def state(self, mtype: str, hostile: bool) -> bytes:
        r = self.rng
        self.t_ms[mtype] += 10
        t = self.t_ms[mtype]
        if mtype == "LOCAL_POSITION_NED":
            vals = dict(
                x=r.uniform(-100, 100),
                y=r.uniform(-100, 100),
                z=r.uniform(-50, 0),
                vx=r.uniform(-10, 10),
                vy=r.uniform(-10, 10),
                vz=r.uniform(-3, 3),
            )
        else:
            vals = dict(
                roll=r.uniform(-0.5, 0.5),
                pitch=r.uniform(-0.5, 0.5),
                yaw=r.uniform(-math.pi, math.pi),
                rollspeed=r.uniform(-3, 3),
                pitchspeed=r.uniform(-3, 3),
                yawspeed=r.uniform(-3, 3),
            )
        if hostile:
            how = r.random()
            if how < 0.25:  # time going backwards
                t = max(0, t - r.randint(11, 3000))
            elif how < 0.4:  # every field hostile
                vals = {k: r.choice(HOSTILE_VALUES) for k in vals}
            else:  # one or two fields hostile or just beyond the bound
                for k in r.sample(list(vals), r.randint(1, 2)):
                    bound = BOUNDS[mtype][k]
                    vals[k] = r.choice([*HOSTILE_VALUES, 1.5 * bound, -1.5 * bound])
        if mtype == "LOCAL_POSITION_NED":
            msg = mavlink.MAVLink_local_position_ned_message(t, **vals)
        else:
            msg = mavlink.MAVLink_attitude_message(t, **vals)
        return msg.pack(self.mav)

    def other(self) -> bytes:
        r = self.rng
        choice = r.randrange(5)
        if choice == 0:
            msg: Any = mavlink.MAVLink_sys_status_message(
                *(r.getrandbits(32) for _ in range(3)),
                r.getrandbits(16),
                r.getrandbits(16),
                r.randint(-32768, 32767),
                r.randint(-128, 127),
                *(r.getrandbits(16) for _ in range(6)),
            )
        elif choice == 1:
            msg = mavlink.MAVLink_extended_sys_state_message(r.getrandbits(8), r.getrandbits(8))
        elif choice == 2:
            msg = mavlink.MAVLink_statustext_message(r.getrandbits(8), r.randbytes(50), 0, 0)
        elif choice == 3:
            msg = mavlink.MAVLink_command_ack_message(
                r.getrandbits(16), r.getrandbits(8), 0, 0, r.getrandbits(8), r.getrandbits(8)
            )
        else:
            msg = mavlink.MAVLink_vfr_hud_message(math.nan, math.inf, 0, 0, 1e30, -math.inf)
        return msg.pack(self.mav)


def tlog_frames(path: str) -> list[Any]:
    """Every record of a .tlog (8-byte timestamp + one raw frame), each frame parsed on its
    own: a frame the link parsed out of garbage cannot desynchronise the reading of the next
    one (as it can in a stream parser)."""
    data = open(path, "rb").read()  # noqa: SIM115
    out: list[Any] = []
    i = 0
    while i + 8 < len(data):
        j = i + 8
        if data[j] == 0xFD:  # MAVLink 2: 10-byte header, payload, CRC, optional signature
            n = 10 + data[j + 1] + 2 + (13 if data[j + 2] & 0x01 else 0)
        elif data[j] == 0xFE:  # MAVLink 1: 6-byte header, payload, CRC
            n = 6 + data[j + 1] + 2
        else:
            raise AssertionError(f"tlog record at {i} does not start a MAVLink frame")
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        msgs = parser.parse_buffer(data[j : j + n]) or []
        out.extend(m for m in msgs if m.get_type() != "BAD_DATA")
        i = j + n
    return out


def classify(frames: list[Any]) -> tuple[int, dict[str, Any]]:
    """(invalid count, last applied message per state type) for the vehicle's frames, by the
    contract: a state message is applied iff every field is finite and within BOUNDS and its
    time is not before the last applied one of its type (a step back > 5 s while disarmed:
    a reboot, applied)."""
    last: dict[str, Any] = {}
    armed = False
    invalid = 0
    for m in frames:
        mtype = m.get_type()
        if m.get_srcSystem() != 1:
            continue
        if mtype == "HEARTBEAT":
            if m.get_srcComponent() == 1 and m.type != 6 and m.autopilot != 8:  # not a GCS
                armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            continue
        if mtype not in BOUNDS:
            continue
        sane = all(
            math.isfinite(float(getattr(m, k))) and abs(float(getattr(m, k))) <= b
            for k, b in BOUNDS[mtype].items()
        )
        prev = last.get(mtype)
        backwards = prev is not None and m.time_boot_ms < prev.time_boot_ms
        if backwards and not armed and prev.time_boot_ms - m.time_boot_ms > 5000:
            backwards = False
        if sane and not backwards:
            last[mtype] = m
        else:
            invalid += 1
    return invalid, last


def test_link_survives_ten_thousand_hostile_frames(tmp_path):
    rng = random.Random(SEED)
    port = held_udp_port()
    tlog = tmp_path / "fuzz.tlog"
    events: list[tuple[str, str, dict[str, Any]]] = []
    link = VehicleLink(
        f"udpin:127.0.0.1:{port}",
        tlog_path=tlog,
        heartbeat_timeout_s=60.0,
        on_event=lambda k, m, d: events.append((k, m, d)),
    )
    link.start()
    tx = HostileSender(port, rng)
    reader_errors: list[str] = []
    reads = [0]
    stop = threading.Event()

    def reader() -> None:  # what the engine and UI do at any rate
        while not stop.is_set():
            try:
                st = link.telemetry()
                if st.has_state():
                    x = st.state_enu()
                    age = st.state_age(time.monotonic())
                    if not (np.all(np.isfinite(x)) and not math.isnan(age[0])):
                        reader_errors.append(f"non-finite state {x} age {age}")
                    reads[0] += 1
                _ = (st.mode_name, st.landed_state_name, st.autopilot_name, st.armed)
            except Exception as exc:  # noqa: BLE001 - the test records any failure
                reader_errors.append(f"{type(exc).__name__}: {exc}")
            time.sleep(0.001)

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    try:
        for _ in range(50):
            tx.send(tx.heartbeat(), "heartbeat")
            if link.telemetry().connected:
                break
            time.sleep(0.05)
        link.wait_heartbeat(5.0)
        t0 = time.monotonic()
        for i in range(N_FRAMES):
            if i % 25 == 0:
                tx.send(tx.heartbeat(), "heartbeat")
            p = rng.random()
            mtype = rng.choice(["LOCAL_POSITION_NED", "ATTITUDE"])
            if p < 0.30:
                tx.send(tx.state(mtype, hostile=False), "valid_state")
            elif p < 0.55:
                tx.send(tx.state(mtype, hostile=True), "hostile_state")
            elif p < 0.65:
                tx.send(rng.randbytes(rng.randint(1, 280)), "random_bytes")
            elif p < 0.75:
                frame = tx.state(mtype, hostile=rng.random() < 0.5)
                tx.send(frame[: rng.randint(1, len(frame) - 1)], "truncated")
            elif p < 0.88:
                frame = bytearray(tx.state(mtype, hostile=rng.random() < 0.5))
                for _ in range(rng.randint(1, 4)):
                    frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
                tx.send(bytes(frame), "bit_flipped")
            else:
                tx.send(tx.other(), "other")
            if i % 8 == 0:
                time.sleep(0.001)  # paced: loopback drops beyond the socket buffer
        # drain: until the link has processed everything that arrived
        last_n, quiet_since = -1, time.monotonic()
        while time.monotonic() - quiet_since < 0.5 and time.monotonic() - t0 < 120:
            n = link.telemetry().messages
            if n != last_n:
                last_n, quiet_since = n, time.monotonic()
            time.sleep(0.05)
        duration = time.monotonic() - t0
        assert link.receiving, "the receive thread died"
        assert link.receive_errors == 0, link._transport.last_callback_error
    finally:
        stop.set()
        th.join(timeout=2)
        st = link.telemetry()
        link.close()
        tx.sock.close()

    assert sum(tx.sent.values()) >= 10_000
    assert reader_errors == [] and reads[0] > 100
    # count and state match the contract on the frames the link received (its tlog)
    expected_invalid, last = classify(tlog_frames(str(tlog)))
    assert expected_invalid >= 0.5 * tx.sent["hostile_state"], (expected_invalid, tx.sent)
    assert st.invalid_count == expected_invalid
    lpn, att = last["LOCAL_POSITION_NED"], last["ATTITUDE"]
    assert st.lpn_time_ms == lpn.time_boot_ms and st.att_time_ms == att.time_boot_ms
    assert st.pos_ned == (lpn.x, lpn.y, lpn.z) and st.vel_ned == (lpn.vx, lpn.vy, lpn.vz)
    assert (st.roll, st.pitch, st.yaw_ned, st.yawspeed_ned) == (
        att.roll,
        att.pitch,
        att.yaw,
        att.yawspeed,
    )
    assert st.invalid_reason != ""
    # the record says what came in, rate-limited: <= 1 event per wall second, counts add up
    inval = [d for k, _m, d in events if k == "telemetry_invalid"]
    assert 1 <= len(inval) <= duration / 1.0 + 2
    counts = [d["count"] for d in inval]
    assert counts == sorted(counts) and counts[-1] <= st.invalid_count
    assert sum(1 + d["not_reported"] for d in inval) == counts[-1]
