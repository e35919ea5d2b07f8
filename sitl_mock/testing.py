"""Run the real mock process from tests: :func:`running_mock` and the ``sitl_mock`` fixture.

    from sitl_mock.testing import running_mock

    with running_mock(speed=5, log="/tmp/run1") as mock:
        conn = mavutil.mavlink_connection(mock.gcs_url)      # pymavlink, GCS link
        # or: await sdk.add_any_connection(mock.mavsdk_url)   # MAVSDK, API link

In a conftest: ``from sitl_mock.testing import sitl_mock  # noqa: F401``; parametrize with
``@pytest.mark.parametrize("sitl_mock", [{"speed": 10}], indirect=True)`` for options.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink


class MockStartError(RuntimeError):
    """The mock process exited or sent no HEARTBEAT within the start timeout."""


def free_udp_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct UDP ports that were free a moment ago (bound to port 0, then closed)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((host, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


@dataclass
class MockHandle:
    """A running mock. URLs point at the ports where the mock *sends* (you listen there).

    ``gcs_url``/``api_url``: pymavlink connection strings (``udpin:127.0.0.1:PORT``);
    ``mavsdk_url``: MAVSDK (``udpin://127.0.0.1:PORT``, the API link like PX4's 14540);
    ``*_listen_port``: where the mock listens (PX4's 18570 / 14580).
    """

    process: subprocess.Popen
    api_port: int
    gcs_port: int
    api_listen_port: int
    gcs_listen_port: int
    sysid: int
    log_dir: Path | None
    args: list[str] = field(default_factory=list)
    stderr_file: Any = None

    def read_stderr(self) -> str:
        """What the process wrote to stderr so far (start-up line, internal errors)."""
        if self.stderr_file is None or self.stderr_file.closed:
            return ""
        self.stderr_file.flush()
        pos = self.stderr_file.tell()
        self.stderr_file.seek(0)
        text = self.stderr_file.read().decode("utf-8", "replace")
        self.stderr_file.seek(pos)
        return text

    @property
    def pid(self) -> int:
        return self.process.pid

    @property
    def gcs_url(self) -> str:
        return f"udpin:127.0.0.1:{self.gcs_port}"

    @property
    def api_url(self) -> str:
        return f"udpin:127.0.0.1:{self.api_port}"

    @property
    def mavsdk_url(self) -> str:
        return f"udpin://127.0.0.1:{self.api_port}"

    @property
    def mavsdk_gcs_url(self) -> str:
        return f"udpin://127.0.0.1:{self.gcs_port}"

    def alive(self) -> bool:
        return self.process.poll() is None

    def stop(self, timeout: float = 5.0) -> int:
        """SIGTERM, wait ``timeout`` s, then SIGKILL; returns the exit code."""
        if self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    self.process.kill()
                self.process.wait(timeout=timeout)
        return int(self.process.returncode)


def _option_args(options: dict[str, Any]) -> list[str]:
    """``{"latency_ms": 20, "wind": (1, 0, 0), "param": ["A=1"]}`` -> CLI flags."""
    args: list[str] = []
    for key, value in options.items():
        flag = "--" + key.replace("_", "-")
        if value is None or value is False:
            continue
        if value is True:
            args.append(flag)
        elif isinstance(value, list):
            for item in value:
                args += [flag, str(item)]
        elif isinstance(value, tuple):
            args += [flag, ",".join(str(v) for v in value)]
        else:
            args += [flag, str(value)]
    return args


def _wait_heartbeat(port: int, proc: subprocess.Popen, timeout: float, key: bytes | None) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(("127.0.0.1", port))
        sock.settimeout(0.2)
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        if key is not None:
            parser.signing.secret_key = key
            parser.signing.allow_unsigned_callback = lambda _m, _i: True
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise MockStartError(f"sitl-mock exited with code {proc.returncode} at start-up")
            try:
                data, _ = sock.recvfrom(65535)
            except TimeoutError:
                continue
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT":
                    return
        raise MockStartError(f"no HEARTBEAT from sitl-mock on port {port} within {timeout} s")
    finally:
        sock.close()


@contextlib.contextmanager
def running_mock(
    start_timeout: float = 15.0, stop_timeout: float = 5.0, **options: Any
) -> Iterator[MockHandle]:
    """Start ``python -m sitl_mock`` on free loopback ports, wait for its first HEARTBEAT,
    yield a :class:`MockHandle`, stop it (SIGTERM then SIGKILL) on exit.

    ``options`` are CLI options with underscores (``speed=10``, ``latency_ms=20``,
    ``wind=(1, 0, 0)``, ``param=["COM_OF_LOSS_T=2"]``, ``log="DIR"``, ``signing_key="FILE"``).
    ``out``/``listen`` are chosen here and must not be given.
    """
    for bad in ("out", "listen"):
        if bad in options:
            raise ValueError(f"running_mock picks the ports itself; do not pass {bad!r}")
    api_out, gcs_out, api_listen, gcs_listen = free_udp_ports(4)
    sysid = int(options.get("sysid", 1))
    args = [
        sys.executable, "-m", "sitl_mock",
        "--out", f"udp:127.0.0.1:{api_out}", "--out", f"udp:127.0.0.1:{gcs_out}",
        "--listen", str(api_listen), "--listen", str(gcs_listen),
    ] + _option_args(options)
    key = None
    if options.get("signing_key"):
        from mavcommon.signing import load_signing_key

        key = load_signing_key(options["signing_key"])
    log_dir = Path(options["log"]) if options.get("log") else None
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    if log_dir is not None:  # keep the process's stderr next to its log
        log_dir.mkdir(parents=True, exist_ok=True)
        stderr_file = open(log_dir / "stderr.txt", "w+b")  # noqa: SIM115 - closed below
    else:
        stderr_file = tempfile.TemporaryFile()  # noqa: SIM115 - closed in the finally below
    proc = subprocess.Popen(args, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=stderr_file)
    handle = MockHandle(proc, api_out, gcs_out, api_listen, gcs_listen, sysid, log_dir, args,
                        stderr_file)
    try:
        try:
            _wait_heartbeat(gcs_out, proc, start_timeout, key)
        except MockStartError as exc:
            handle.stop(stop_timeout)
            stderr_file.seek(0)
            err = stderr_file.read().decode("utf-8", "replace")[-2000:]
            raise MockStartError(f"{exc}\n--- sitl-mock stderr ---\n{err}") from None
        yield handle
    finally:
        handle.stop(stop_timeout)
        stderr_file.close()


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

    def wait_heartbeat(self, timeout: float = 10.0) -> Any:
        return self.wait("HEARTBEAT", lambda m: m.autopilot == 12, timeout)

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
