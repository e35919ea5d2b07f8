"""Test helpers around the real mock process: the ``sitl_mock`` fixture and :class:`MavClient`.

    from sitl_mock.testing import MavClient, running_mock

    with running_mock(speed=5) as mock, MavClient(mock.gcs_url) as c:
        c.wait_heartbeat()

In a conftest: ``from sitl_mock.testing import sitl_mock  # noqa: F401``; parametrize with
``@pytest.mark.parametrize("sitl_mock", [{"speed": 10}], indirect=True)`` for options.
The launcher itself (:func:`running_mock`, :class:`MockHandle`) is product code in
:mod:`sitl_mock.launcher`, re-exported here.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from typing import Any

from mavcommon.held_ports import HeldUdpPort

from .launcher import MockHandle, MockStartError, running_mock

__all__ = ["MavClient", "MockHandle", "MockStartError", "held_udp_port", "running_mock",
           "sitl_mock"]

#: the holders :func:`held_udp_port` made, kept for the life of this process
_HELD: list[HeldUdpPort] = []


def held_udp_port() -> int:
    """A 127.0.0.1 UDP port held (parked, :mod:`mavcommon.held_ports`) until this process
    exits: a listener the test opens there (pymavlink's ``udpin:127.0.0.1:PORT``, in this
    process or one it starts) binds beside the holder, and no other process is given the port
    in between, as it may be one that was bound to port 0 and closed."""
    held = HeldUdpPort()
    held.park()
    _HELD.append(held)
    return held.port


try:
    import pytest
except ImportError:  # pragma: no cover - pytest is a dev dependency
    pytest = None

if pytest is not None:

    @pytest.fixture
    def sitl_mock(request: Any) -> Iterator[MockHandle]:
        """A running mock (options from indirect parametrization, default ``speed=1``)."""
        options = dict(getattr(request, "param", None) or {})
        with running_mock(**options) as handle:
            yield handle


class MavClient:
    """A small pymavlink ground station for tests (blocking, every wait has a timeout).

    Keeps the latest message of each type in :attr:`latest` and every STATUSTEXT text in
    :attr:`statustexts`. ``key`` enables MAVLink 2 signing (32-byte secret key).
    """

    def __init__(self, url: str, sysid: int = 255, compid: int = 190,
                 key: bytes | None = None, target_system: int = 1) -> None:
        os.environ["MAVLINK20"] = "1"  # pymavlink: speak MAVLink 2 (needed for signing)
        # lazy: mavutil loads its default dialect (~0.5 s), with MAVLINK20 set just above;
        # only a test that opens a MavClient pays for it
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(
            url, source_system=sysid, source_component=compid, dialect="common"
        )
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.target = target_system
        self.latest: dict[str, Any] = {}
        self.statustexts: list[str] = []
        self.received: list[Any] = []
        self.keep: set[str] = set()

    @property
    def mav(self) -> Any:
        return self.conn.mav

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> MavClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def pump(self, timeout: float = 0.0) -> Any | None:
        """Receive at most one message (waiting up to ``timeout`` s); returns it or None."""
        m = self.conn.recv_match(blocking=timeout > 0, timeout=timeout if timeout > 0 else None)
        if m is None:
            return None
        t = m.get_type()
        if t == "BAD_DATA":
            return None
        self.latest[t] = m
        if t == "STATUSTEXT":
            self.statustexts.append(str(m.text))
        if t in self.keep:
            self.received.append(m)
        return m

    def drain(self, duration: float = 0.0) -> None:
        """Receive everything for ``duration`` wall s (0: only what is queued)."""
        end = time.monotonic() + duration
        while True:
            left = end - time.monotonic()
            if self.pump(max(left, 0.0) if left > 0 else 0.0) is None and left <= 0:
                return

    def wait(self, mtype: str, cond: Any = None, timeout: float = 5.0) -> Any:
        """Next ``mtype`` message satisfying ``cond(msg)``; AssertionError on timeout."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.pump(min(0.2, max(end - time.monotonic(), 0.001)))
            if m is not None and m.get_type() == mtype and (cond is None or cond(m)):
                return m
        raise AssertionError(f"no {mtype} (matching) within {timeout} s")

    def wait_heartbeat(self, timeout: float = 10.0, autopilot: int = 12) -> Any:
        """Next HEARTBEAT from a vehicle with MAV_AUTOPILOT ``autopilot`` (12 PX4, 3 ArduPilot)."""
        return self.wait("HEARTBEAT", lambda m: m.autopilot == autopilot, timeout)

    def send_heartbeat(self) -> None:
        self.mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID

    def command(self, command: int, *params: float, timeout: float = 3.0,
                target_system: int | None = None) -> Any:
        """COMMAND_LONG; returns the matching COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        ts = self.target if target_system is None else target_system
        self.mav.command_long_send(ts, 1, command, 0, *p)
        return self.wait("COMMAND_ACK", lambda m: m.command == command, timeout)

    def command_int(self, command: int, p1: float = 0, p2: float = 0, p3: float = 0,
                    p4: float = 0, x: int = 0, y: int = 0, z: float = 0,
                    timeout: float = 3.0, frame: int = 0) -> Any:
        """COMMAND_INT (``frame`` MAV_FRAME, default 0 GLOBAL); returns the COMMAND_ACK."""
        self.mav.command_int_send(self.target, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z)
        return self.wait("COMMAND_ACK", lambda m: m.command == command, timeout)

    def set_mode(self, main: int, sub: int = 0, timeout: float = 3.0) -> Any:
        """DO_SET_MODE (custom PX4 main/sub); returns the ACK (confirm with wait_mode)."""
        return self.command(176, 1, main, sub, timeout=timeout)

    def mode(self) -> tuple[int, int] | None:
        hb = self.latest.get("HEARTBEAT")
        if hb is None:
            return None
        return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF

    def wait_mode(self, main: int, sub: int = 0, timeout: float = 5.0) -> Any:
        want = (main << 16) | (sub << 24)
        return self.wait("HEARTBEAT", lambda m: m.autopilot == 12 and m.custom_mode == want,
                         timeout)

    def armed(self) -> bool:
        hb = self.latest.get("HEARTBEAT")
        return bool(hb is not None and hb.base_mode & 0x80)

    def set_interval(self, msg_id: int, rate_hz: float) -> Any:
        return self.command(511, msg_id, 1e6 / rate_hz if rate_hz > 0 else -1)

    def send_velocity(self, frame: int, vx: float, vy: float, vz: float,
                      yaw_rate: float = 0.0, type_mask: int = 0x05C7,
                      yaw: float = 0.0) -> None:
        """SET_POSITION_TARGET_LOCAL_NED velocity (+ yaw rate) setpoint (NED/FRD m/s, rad/s)."""
        self.mav.set_position_target_local_ned_send(
            0, self.target, 1, frame, type_mask, 0, 0, 0, vx, vy, vz, 0, 0, 0, yaw, yaw_rate
        )

    def stream(self, duration: float, rate_hz: float, send: Any) -> None:
        """Call ``send()`` at ``rate_hz`` (wall) for ``duration`` wall s, pumping messages."""
        period = 1.0 / rate_hz
        end = time.monotonic() + duration
        nxt = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= end:
                return
            if now >= nxt:
                send()
                nxt += period
                if nxt < now:
                    nxt = now + period
            self.pump(max(min(nxt, end) - time.monotonic(), 0.0005))
