"""The mock's UDP links: sockets, MAVLink 2 framing and signing, --loss and --latency-ms.

One UDP socket per link, bound to ``listen`` (PX4: 14580 API link, 18570 GCS link). Each link
sends to its ``out`` address until someone sends it a valid frame; then it replies to the last
sender, as PX4 does. ``--latency-ms`` delays are simulated time (they freeze with the clock);
``--loss`` drops a fraction of datagrams both ways; ``--blackout T0:DURATION`` drops every
datagram both ways, on every link, from simulated time T0 for DURATION s (a link that goes
away; lockstep's clock frames are not the link's and pass). The per-link command token
bucket is wall time on purpose: it protects the process's CPU from floods, not a vehicle
behaviour.
"""

from __future__ import annotations

import contextlib
import heapq
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mavcommon.signing import allow_unsigned, signing_timestamp_now

#: Command rate limit per link (token bucket, wall time): refill per s and burst size.
CMD_RATE_PER_S = 200.0
CMD_BURST = 100.0
#: the largest datagram a batch sends (bytes; well under loopback's and Ethernet's MTU)
BATCH_BYTES = 1400


@dataclass
class LinkSpec:
    """One MAVLink UDP link: where it listens and where it sends first; 'api' or 'gcs' rates."""

    listen_host: str
    listen_port: int
    out_host: str
    out_port: int
    kind: str = "gcs"


class _Capture:
    """File-like sink for pymavlink's ``*_send`` helpers: keeps the frames written."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.frames.append(bytes(buf))


class Link:
    """Runtime state of one link: socket, MAVLink encoder/parser, reply target, stream table.

    ``intervals``/``next_due`` (simulated s) are the telemetry schedule of this link, keyed by
    message id; ``default_intervals`` what MAV_CMD_SET_MESSAGE_INTERVAL with 0 restores.
    """

    def __init__(self, index: int, spec: LinkSpec, sysid: int,
                 default_rates_hz: dict[int, float]) -> None:
        self.index = index
        self.spec = spec
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((spec.listen_host, spec.listen_port))
        self.sock.setblocking(False)
        self.local_port = self.sock.getsockname()[1]
        self.target: tuple[str, int] = (spec.out_host, spec.out_port)
        self.capture = _Capture()
        self.mav = mavlink.MAVLink(self.capture, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.default_intervals = {k: 1.0 / v for k, v in default_rates_hz.items()}
        self.intervals: dict[int, float] = dict(self.default_intervals)
        self.next_due: dict[int, float] = {k: 0.0 for k in self.intervals}
        self.tokens = CMD_BURST
        self.token_time = time.monotonic()

    def enable_signing(self, key: bytes) -> None:
        """Sign everything sent; accept unsigned only HEARTBEAT and RADIO_STATUS."""
        s = self.mav.signing
        s.secret_key = key
        s.sign_outgoing = True
        s.allow_unsigned_callback = allow_unsigned
        s.link_id = self.index
        s.timestamp = signing_timestamp_now()

    def reset_parser(self) -> None:
        """Forget partial frames (each UDP datagram is parsed on its own)."""
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    def take_token(self) -> bool:
        """One command's worth of the wall-time token bucket; False: flood, drop it."""
        now = time.monotonic()
        self.tokens = min(CMD_BURST, self.tokens + (now - self.token_time) * CMD_RATE_PER_S)
        self.token_time = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


class LinkSet:
    """All links of the mock, with the fault injection between them and the wire.

    ``count(key)`` is the server's statistics counter; ``on_frame(t_sim, raw)`` (optional) sees
    every frame sent (the traffic log). Inbound datagrams that survive loss and latency are
    returned to the caller to parse (:meth:`accept` / :meth:`release`).
    """

    def __init__(self, specs: list[LinkSpec], sysid: int,
                 default_rates: Callable[[str], dict[int, float]],
                 count: Callable[[str], None], rng: np.random.Generator,
                 loss: float = 0.0, latency_s: float = 0.0,
                 signing_key: bytes | None = None,
                 on_frame: Callable[[float, bytes], None] | None = None,
                 blackouts: Sequence[tuple[float, float]] = ()) -> None:
        self.links = [Link(i, spec, sysid, default_rates(spec.kind))
                      for i, spec in enumerate(specs)]
        self.count = count
        self.rng = rng
        self.loss = float(loss)
        self.latency_s = float(latency_s)
        #: --blackout windows: (start, end) in simulated s, every datagram dropped both ways
        self.blackouts = [(float(a), float(b)) for a, b in blackouts]
        self.signing_key = signing_key
        self.on_frame = on_frame
        self.tx_count = 0
        #: while batching (lockstep: one grant's frames), link index -> frames held back
        self._batch: dict[int, list[bytes]] | None = None
        self._delayed: list[tuple[float, int, str, int, Any]] = []
        self._seq = 0
        if signing_key is not None:
            for link in self.links:
                link.enable_signing(signing_key)

    # ------------------------------------------------------------------ sending
    def emit(self, link: Link, buf: bytes, t_sim: float) -> None:
        """Send one packed frame at simulated ``t_sim`` (subject to --loss / --latency-ms)."""
        link.mav.seq = (link.mav.seq + 1) % 256
        if self.on_frame is not None:
            self.on_frame(t_sim, buf)
        if self.blacked_out(t_sim):
            self.count("dropped_out_blackout")
            return
        if self.loss > 0 and self.rng.random() < self.loss:
            self.count("dropped_out_loss")
            return
        if self.latency_s > 0:
            self._delay(t_sim, "out", link.index, buf)
            return
        self._sendto(link, buf)

    def emit_now(self, link: Link, buf: bytes, t_sim: float) -> None:
        """Send one packed frame now, past --loss and --latency-ms (the lockstep clock)."""
        link.mav.seq = (link.mav.seq + 1) % 256
        if self.on_frame is not None:
            self.on_frame(t_sim, buf)
        self._sendto(link, buf)

    def begin_batch(self) -> None:
        """Hold every frame sent from now on until :meth:`flush` (several MAVLink frames per
        UDP datagram, as PX4 packs its UDP link: one wake-up of the receiver per datagram)."""
        if self._batch is None:
            self._batch = {}

    def flush(self) -> None:
        """Send the held frames, each link's in order, in datagrams of at most BATCH_BYTES."""
        batch, self._batch = self._batch, None
        for index, frames in (batch or {}).items():
            link = self.links[index]
            chunk = bytearray()
            for buf in frames:
                if chunk and len(chunk) + len(buf) > BATCH_BYTES:
                    self._sendto(link, bytes(chunk))
                    chunk = bytearray()
                chunk += buf
            if chunk:
                self._sendto(link, bytes(chunk))

    def _sendto(self, link: Link, buf: bytes) -> None:
        if self._batch is not None:
            self._batch.setdefault(link.index, []).append(buf)
            return
        try:
            link.sock.sendto(buf, link.target)
            self.tx_count += 1
        except OSError:
            self.count("send_errors")

    def _delay(self, t_sim: float, kind: str, link_index: int, payload: Any) -> None:
        self._seq += 1
        heapq.heappush(self._delayed, (t_sim + self.latency_s, self._seq, kind, link_index,
                                       payload))

    # ------------------------------------------------------------------ receiving
    def accept(self, link: Link, data: bytes, addr: tuple[str, int],
               t_sim: float) -> bool:
        """A datagram arrived: True if it is to be parsed now (not lost, not delayed)."""
        if self.blacked_out(t_sim):
            self.count("dropped_in_blackout")
            return False
        if self.loss > 0 and self.rng.random() < self.loss:
            self.count("dropped_in_loss")
            return False
        if self.latency_s > 0:
            self._delay(t_sim, "in", link.index, (data, addr))
            return False
        return True

    def release(self, t_sim: float) -> list[tuple[Link, bytes, tuple[str, int]]]:
        """Send the delayed outbound frames due by ``t_sim``; return the inbound ones due."""
        inbound: list[tuple[Link, bytes, tuple[str, int]]] = []
        while self._delayed and self._delayed[0][0] <= t_sim:
            _, _, kind, li, payload = heapq.heappop(self._delayed)
            link = self.links[li]
            if self.blacked_out(t_sim):  # due inside a blackout: lost with the link
                self.count(f"dropped_{kind}_blackout")
            elif kind == "out":
                self._sendto(link, payload)
            else:
                inbound.append((link, payload[0], payload[1]))
        return inbound

    def blacked_out(self, t_sim: float) -> bool:
        """``t_sim`` (simulated s) is inside a --blackout window: the link is gone."""
        return any(a <= t_sim < b for a, b in self.blackouts)

    def next_release(self) -> float | None:
        """Simulated time of the next delayed datagram, None if none is queued."""
        return self._delayed[0][0] if self._delayed else None

    def refresh_signing(self) -> None:
        """Keep outgoing signing timestamps at least the wall clock's (MAVLink signing rule)."""
        if self.signing_key is None:
            return
        ts = signing_timestamp_now()
        for link in self.links:
            if link.mav.signing.timestamp < ts:
                link.mav.signing.timestamp = ts

    def close(self) -> None:
        for link in self.links:
            with contextlib.suppress(OSError):
                link.sock.close()
