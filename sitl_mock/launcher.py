"""Start the real mock process on free loopback ports: :func:`running_mock`, :class:`MockHandle`.

Product code: ``gcs run``/``gcs fly`` start the bundled vehicle through it, tests too (via
:mod:`sitl_mock.testing`, which re-exports it next to the pytest fixture).

    with running_mock(speed=5, log="/tmp/run1") as mock:
        conn = mavutil.mavlink_connection(mock.gcs_url)      # pymavlink, GCS link
        # or: await sdk.add_any_connection(mock.mavsdk_url)   # MAVSDK, API link

The process is ``python -m sitl_mock`` with four free 127.0.0.1 UDP ports (two it sends to, two
it listens on); start-up waits (bounded) for its first HEARTBEAT; stop is SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import argparse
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

from mavcommon.signing import load_signing_key

__all__ = [
    "MockHandle", "MockStartError", "check_options", "free_udp_ports", "running_mock",
    "spawn_mock", "stop_mock",
]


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
    #: the signing key the mock's frames carry (None: unsigned)
    key: bytes | None = None
    #: the socket on ``gcs_port`` that :meth:`wait_started` reads the first HEARTBEAT from
    hb_sock: socket.socket | None = None

    def wait_started(self, timeout: float = 15.0, stop_timeout: float = 5.0) -> None:
        """Wait (at most ``timeout`` wall s) for the process's first HEARTBEAT on its GCS
        link. MockStartError, with the tail of its stderr, if it exits or stays silent (the
        process is stopped then)."""
        sock, self.hb_sock = self.hb_sock, None
        if sock is None:
            return
        try:
            _wait_heartbeat(sock, self.process, timeout, self.key)
        except MockStartError as exc:
            self.stop(stop_timeout)
            raise MockStartError(f"{exc}\n--- sitl-mock stderr ---\n{self.read_stderr()[-2000:]}"
                                 ) from None
        finally:
            sock.close()

    def close(self) -> None:
        """Release what the handle holds (its stderr file, the start-up socket); after
        :meth:`stop`."""
        if self.hb_sock is not None:
            self.hb_sock.close()
            self.hb_sock = None
        if self.stderr_file is not None:
            self.stderr_file.close()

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
        else:
            text = ",".join(str(v) for v in value) if isinstance(value, tuple) else str(value)
            # "--wind=-1,0,0": a value starting with "-" would read as an option
            args += [f"{flag}={text}"] if text.startswith("-") else [flag, text]
    return args


def _wait_heartbeat(sock: socket.socket, proc: subprocess.Popen, timeout: float,
                    key: bytes | None) -> None:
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
    raise MockStartError(
        f"no HEARTBEAT from sitl-mock on port {sock.getsockname()[1]} within {timeout} s")


def check_options(**options: Any) -> None:
    """Validate ``options`` (as :func:`running_mock` takes them) the way the mock process will,
    without starting it: ValueError with one line naming the option and the reason (an
    unknown option, a bad value), e.g. ``--autopilot: invalid choice: 'apm' ...``."""
    # lazy: the mock's own parser loads the whole vehicle (server, plant, NumPy); running_mock
    # only starts a process, and the station imports this module to do just that
    from .cli import build_parser, config_from_args, dialect_from_args

    class _Parser(argparse.ArgumentParser):
        def error(self, message: str) -> Any:  # raise instead of printing usage and exiting
            raise ValueError(message)

    parser = build_parser(_Parser)
    argv = ["--out", "udp:127.0.0.1:9", "--listen", "0"] + _option_args(options)
    ns = parser.parse_args(argv)
    dialect_from_args(ns)  # CliError is a ValueError naming the option
    config_from_args(ns)


def spawn_mock(**options: Any) -> MockHandle:
    """Start ``python -m sitl_mock`` on free loopback ports and return at once (the process is
    still starting: :meth:`MockHandle.wait_started` waits for it). ``options`` as for
    :func:`running_mock`. The caller stops the handle (:meth:`MockHandle.stop`, then
    :meth:`MockHandle.close`)."""
    for bad in ("out", "listen"):
        if bad in options:
            raise ValueError(f"running_mock picks the ports itself; do not pass {bad!r}")
    api_out, gcs_out, api_listen, gcs_listen = free_udp_ports(4)
    sysid = int(options.get("sysid", int(options.get("instance", 0)) + 1))  # as --instance
    args = [
        sys.executable, "-m", "sitl_mock",
        "--out", f"udp:127.0.0.1:{api_out}", "--out", f"udp:127.0.0.1:{gcs_out}",
        "--listen", str(api_listen), "--listen", str(gcs_listen),
    ] + _option_args(options)
    key = None
    if options.get("signing_key"):
        key = load_signing_key(options["signing_key"])
    log_dir = Path(options["log"]) if options.get("log") else None
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    if log_dir is not None:  # keep the process's stderr next to its log
        log_dir.mkdir(parents=True, exist_ok=True)
        stderr_file = open(log_dir / "stderr.txt", "w+b")  # noqa: SIM115 - closed by close()
    else:
        stderr_file = tempfile.TemporaryFile()  # noqa: SIM115 - closed by close()
    # the GCS link's port is bound before the process starts, so its first HEARTBEAT is
    # never sent to a port nobody holds yet (wait_started reads it from there)
    hb_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        hb_sock.bind(("127.0.0.1", gcs_out))
        proc = subprocess.Popen(args, env=env, stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=stderr_file)
    except BaseException:
        hb_sock.close()
        stderr_file.close()
        raise
    return MockHandle(proc, api_out, gcs_out, api_listen, gcs_listen, sysid, log_dir, args,
                      stderr_file, key, hb_sock)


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
    handle = spawn_mock(**options)
    try:
        handle.wait_started(start_timeout, stop_timeout)
        yield handle
    finally:
        stop_mock(handle, stop_timeout)


def stop_mock(handle: MockHandle, timeout: float = 5.0) -> int:
    """Stop a mock started by :func:`spawn_mock` (SIGTERM, then SIGKILL after ``timeout``)
    and release its handle; its exit code."""
    try:
        return handle.stop(timeout)
    finally:
        handle.close()
