"""A hostile vehicle for tests: valid PX4 heartbeats and health, garbage state.

    python tests/integration/hostile_vehicle.py --port P --frames 12000 --summary out.json

sends, over UDP to 127.0.0.1:P (where the ground station listens, ``udpin:127.0.0.1:P``), as
MAVLink 2 from system 1 / component 1:

* HEARTBEAT (PX4, quadrotor, AUTO.LOITER, disarmed) every 0.1 s, SYS_STATUS (every sensor
  present, enabled and healthy, battery 90 %) and EXTENDED_SYS_STATE (on the ground) every
  0.2 s: a vehicle that looks ready to arm;
* at least ``--frames`` hostile frames, in random order: ATTITUDE and LOCAL_POSITION_NED
  carrying NaN, +inf, -inf or 1e30 in a random field, state frames with ``time_boot_ms``
  going backwards, random bytes, truncated frames and frames with one bit flipped;
* with ``--valid-every K`` (K > 0) every K-th frame is a *valid* LOCAL_POSITION_NED +
  ATTITUDE pair (at rest on the ground), so a station has a fresh state to be tempted by.

It answers COMMAND_LONG with COMMAND_ACK: MAV_CMD_COMPONENT_ARM_DISARM is DENIED (and
counted: a station must never ask), everything else ACCEPTED. At the end (``--duration`` wall
seconds, at least until every hostile frame was sent) it writes ``--summary``: the frames sent
by kind and the commands received.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import random
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

#: PX4 AUTO.LOITER: custom_mode = (main 4 << 16) | (sub 3 << 24)
LOITER = (4 << 16) | (3 << 24)
BAD_VALUES = (math.nan, math.inf, -math.inf, 1e30, -1e30)
LPN_FIELDS = ("x", "y", "z", "vx", "vy", "vz")
ATT_FIELDS = ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")
KINDS = (
    "lpn_bad_value",
    "att_bad_value",
    "time_backwards",
    "random_bytes",
    "truncated",
    "bit_flipped",
)


class Hostile:
    """The hostile vehicle's frame factory and socket (see the module docstring)."""

    def __init__(self, port: int, seed: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=1, source_component=1, dialect="common"
        )
        self.rng = random.Random(seed)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.t0 = time.monotonic()
        self.sent: Counter[str] = Counter()
        self.commands: Counter[int] = Counter()
        self.arm_requests = 0

    def ms(self) -> int:
        return int((time.monotonic() - self.t0) * 1000.0) + 1000

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        return bytes(msg.pack(self.mav))

    def send(self, data: bytes, kind: str) -> None:
        try:
            self.conn.write(data)
        except OSError:
            return
        self.sent[kind] += 1

    def lpn(self, **bad: float) -> mavlink.MAVLink_message:
        v = {k: 0.0 for k in LPN_FIELDS}
        v.update(bad)
        return mavlink.MAVLink_local_position_ned_message(self.ms(), **v)

    def att(self, **bad: float) -> mavlink.MAVLink_message:
        v = {k: 0.0 for k in ATT_FIELDS}
        v.update(bad)
        return mavlink.MAVLink_attitude_message(self.ms(), **v)

    def healthy(self) -> None:
        """HEARTBEAT, SYS_STATUS and EXTENDED_SYS_STATE of a vehicle ready to arm."""
        hb = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER, mavlink.MAV_STATE_STANDBY, 3,
        )
        self.send(self.pack(hb), "heartbeat")

    def health(self) -> None:
        sensors = 0x3FFFFFFF
        ss = mavlink.MAVLink_sys_status_message(
            sensors, sensors, sensors, 100, 12600, -1, 90, 0, 0, 0, 0, 0, 0
        )
        self.send(self.pack(ss), "sys_status")
        ess = mavlink.MAVLink_extended_sys_state_message(0, mavlink.MAV_LANDED_STATE_ON_GROUND)
        self.send(self.pack(ess), "extended_sys_state")

    def valid_state(self) -> None:
        self.send(self.pack(self.att()), "valid_state")
        self.send(self.pack(self.lpn()), "valid_state")

    def hostile_frame(self) -> None:
        rng = self.rng
        kind = rng.choice(KINDS)
        if kind == "lpn_bad_value":
            data = self.pack(self.lpn(**{rng.choice(LPN_FIELDS): rng.choice(BAD_VALUES)}))
        elif kind == "att_bad_value":
            data = self.pack(self.att(**{rng.choice(ATT_FIELDS): rng.choice(BAD_VALUES)}))
        elif kind == "time_backwards":
            msg = rng.choice((self.lpn, self.att))()
            msg.time_boot_ms = max(0, self.ms() - rng.randint(50, 4000))
            data = self.pack(msg)
        elif kind == "random_bytes":
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300)))
        else:
            make, field = rng.choice(((self.lpn, "x"), (self.att, "roll")))
            msg = make(**({field: rng.choice(BAD_VALUES)} if rng.random() < 0.5 else {}))
            frame = bytearray(self.pack(msg))
            if kind == "truncated":
                data = bytes(frame[: rng.randint(1, len(frame) - 1)])
            else:
                i = rng.randrange(len(frame))
                frame[i] ^= 1 << rng.randrange(8)
                data = bytes(frame)
        self.send(data, kind)

    def answer(self) -> None:
        """ACK the station's commands (arming DENIED and counted)."""
        while True:
            try:
                m = self.conn.recv_match(blocking=False)
            except Exception:  # a frame we cannot parse: ours to ignore
                continue
            if m is None:
                return
            if m.get_type() != "COMMAND_LONG":
                continue
            self.commands[int(m.command)] += 1
            result = mavlink.MAV_RESULT_ACCEPTED
            if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                self.arm_requests += 1
                result = mavlink.MAV_RESULT_DENIED
            ack = mavlink.MAVLink_command_ack_message(m.command, result, 0, 0, 255, 190)
            self.send(self.pack(ack), "command_ack")


def run(port: int, frames: int, duration_s: float, valid_every: int, rate_hz: float,
        seed: int, summary: Path | None) -> dict:
    """Be hostile for ``duration_s`` wall seconds (and until ``frames`` were sent)."""
    h = Hostile(port, seed)
    n = 0
    next_hb = next_health = 0.0
    start = time.monotonic()
    period = 1.0 / rate_hz
    next_frame = start
    while True:
        now = time.monotonic()
        if now - start >= duration_s and n >= frames:
            break
        if now >= next_hb:
            h.healthy()
            next_hb = now + 0.1
        if now >= next_health:
            h.health()
            next_health = now + 0.2
        h.answer()
        while next_frame <= now:
            n += 1
            if valid_every > 0 and n % valid_every == 0:
                h.valid_state()
            else:
                h.hostile_frame()
            next_frame += period
        time.sleep(0.002)
    out = {
        "hostile_frames": sum(h.sent[k] for k in KINDS),
        "sent": dict(h.sent),
        "arm_requests": h.arm_requests,
        "commands": {str(k): v for k, v in h.commands.items()},
    }
    if summary is not None:
        summary.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
    h.conn.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, required=True, help="UDP port the station listens on")
    ap.add_argument("--frames", type=int, default=10_000, help="hostile frames, at least")
    ap.add_argument("--duration", type=float, default=10.0, help="wall seconds, at least")
    ap.add_argument("--valid-every", type=int, default=0, help="every K-th frame valid")
    ap.add_argument("--rate", type=float, default=4000.0, help="hostile frames per second")
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--summary", type=Path, default=None)
    a = ap.parse_args()
    run(a.port, a.frames, a.duration, a.valid_every, a.rate, a.seed, a.summary)


if __name__ == "__main__":
    main()


class CorruptingProxy:
    """A UDP relay between a vehicle and a ground station that turns the vehicle hostile on
    demand: every datagram from the vehicle (sent to ``vehicle_out_port``) goes on to the
    station at ``gcs_port``, every datagram from the station back to the vehicle's
    ``vehicle_listen_port``. After :meth:`corrupt` each LOCAL_POSITION_NED and ATTITUDE of the
    vehicle is re-packed (same sequence number and ids, valid CRC) with NaN, +-inf or 1e30 in
    one field; everything else (heartbeats, health, acks) passes unchanged. ``corrupted``
    counts the frames changed. Run in threads of the test process; :meth:`close` stops it."""

    def __init__(self, vehicle_out_port: int, vehicle_listen_port: int, gcs_port: int,
                 seed: int = 5) -> None:
        import socket
        import threading

        self._vehicle_in = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # the launcher holds the mock's out ports: bind beside its holder (docs/mock.md, Ports)
        self._vehicle_in.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._vehicle_in.bind(("127.0.0.1", vehicle_out_port))
        self._vehicle_in.settimeout(0.1)
        self._gcs_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._gcs_side.settimeout(0.1)
        self._gcs_addr = ("127.0.0.1", gcs_port)
        self._vehicle_addr = ("127.0.0.1", vehicle_listen_port)
        self._rng = random.Random(seed)
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._packer = mavlink.MAVLink(None)
        self._stop = threading.Event()
        self._bad = threading.Event()
        self.corrupted = 0
        self.forwarded = 0
        self._threads = [
            threading.Thread(target=self._up, daemon=True),
            threading.Thread(target=self._down, daemon=True),
        ]
        for t in self._threads:
            t.start()

    def corrupt(self) -> None:
        """From now on the vehicle's state messages carry garbage."""
        self._bad.set()

    def _rewrite(self, data: bytes) -> bytes:
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception:  # not ours to judge: pass it on
            return data
        if len(msgs) != 1 or msgs[0].get_type() not in ("LOCAL_POSITION_NED", "ATTITUDE"):
            return data
        m = msgs[0]
        names = LPN_FIELDS if m.get_type() == "LOCAL_POSITION_NED" else ATT_FIELDS
        setattr(m, self._rng.choice(names), self._rng.choice(BAD_VALUES))
        self._packer.seq = m.get_seq()
        self._packer.srcSystem = m.get_srcSystem()
        self._packer.srcComponent = m.get_srcComponent()
        self.corrupted += 1
        return bytes(m.pack(self._packer))

    def _up(self) -> None:  # vehicle -> station
        while not self._stop.is_set():
            try:
                data, _ = self._vehicle_in.recvfrom(65536)
            except OSError:
                continue
            if self._bad.is_set():
                data = self._rewrite(data)
            self.forwarded += 1
            with contextlib.suppress(OSError):
                self._gcs_side.sendto(data, self._gcs_addr)

    def _down(self) -> None:  # station -> vehicle
        while not self._stop.is_set():
            try:
                data, _ = self._gcs_side.recvfrom(65536)
            except OSError:
                continue
            with contextlib.suppress(OSError):
                self._vehicle_in.sendto(data, self._vehicle_addr)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._vehicle_in.close()
        self._gcs_side.close()
