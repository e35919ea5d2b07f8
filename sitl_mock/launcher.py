"""Start the real mock process on loopback ports nobody else can be given: :func:`running_mock`,
:class:`MockHandle`.

Product code: ``gcs run``/``gcs fly`` start the bundled vehicle through it, tests too (via
:mod:`sitl_mock.testing`, which re-exports it next to the pytest fixture).

    with running_mock(speed=5, log="/tmp/run1") as mock:
        conn = mavutil.mavlink_connection(mock.gcs_url)      # pymavlink, GCS link
        # or: await sdk.add_any_connection(mock.mavsdk_url)   # MAVSDK, API link

The process is ``python -m sitl_mock`` (:func:`spawn_mock` starts it and returns at once,
:meth:`MockHandle.wait_started` waits for it, :func:`stop_mock` stops it; :func:`running_mock`
does all three). No port number is handed on while nobody holds it
(docs/mock.md, "Ports"): the two ports it sends to are held here
(:class:`mavcommon.held_ports.HeldUdpPort`) from before it starts until it is stopped, and a
listener binds beside the holder (pymavlink's and MAVSDK's ``udpin`` set ``SO_REUSEADDR``);
the two it listens on it binds itself on port 0 (``--listen 0``) and reports in its
``--ready-file`` (written before it sends anything). Start-up waits (bounded) for the first
HEARTBEAT, then reads that file; stop is SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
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

from mavcommon.held_ports import HeldUdpPort, hold_udp_ports
from mavcommon.signing import load_signing_key

__all__ = ["MockHandle", "MockStartError", "check_options", "running_mock", "spawn_mock",
           "stop_mock"]

#: sitl-mock options the launcher sets itself
LAUNCHER_OPTIONS = ("out", "listen", "ready_file")


class MockStartError(RuntimeError):
    """The mock process exited, bound no links, or sent no HEARTBEAT within the start timeout;
    ``str()`` is one line saying which (with the process's last stderr line, if any)."""


@dataclass
class MockHandle:
    """A running mock. URLs point at the ports where the mock *sends* (you listen there).

    ``gcs_url``/``api_url``: pymavlink connection strings (``udpin:127.0.0.1:PORT``);
    ``mavsdk_url``: MAVSDK (``udpin://127.0.0.1:PORT``, the API link like PX4's 14540);
    ``*_listen_port``: where the mock listens (PX4's 18570 / 14580), bound by the mock itself
    and known once :meth:`wait_started` returned (0 before). ``api_port``/``gcs_port`` stay
    held by this process until :meth:`close`: listen there with a socket that sets
    ``SO_REUSEADDR`` and binds 127.0.0.1 (pymavlink's ``udpin``, MAVSDK's ``udpin://`` do).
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
    #: (its holder's; None once started)
    hb_sock: socket.socket | None = None
    #: the holders of ``api_port`` and ``gcs_port`` (closed by :meth:`close`)
    held: list[HeldUdpPort] = field(default_factory=list)
    #: where the process writes its bound ports (``--ready-file``), in a directory of its own
    ready_file: Path | None = None

    def wait_started(self, timeout: float = 15.0, stop_timeout: float = 5.0) -> None:
        """Wait (at most ``timeout`` wall s) for the process's first HEARTBEAT on its GCS link,
        then read the ports it bound from its ready file; returns at once once started.
        MockStartError (one line, with the last line of its stderr) if it exits, binds nothing
        or stays silent (the process is stopped then)."""
        sock, self.hb_sock = self.hb_sock, None
        if sock is None:
            return
        try:
            # the mock writes its ready file before it sends anything: once a HEARTBEAT came,
            # the file is there (no polling for it)
            if not _wait_heartbeat(sock, self.process, time.monotonic() + timeout, self.key):
                raise _start_failure(self.process, self.ready_file, self.gcs_port, timeout)
            if self.ready_file is not None:
                ports = _read_ready(self.ready_file)
                if ports is None:
                    raise MockStartError("sitl-mock sent a HEARTBEAT but wrote no ready file")
                (_, self.api_listen_port), (_, self.gcs_listen_port) = ports
        except MockStartError as exc:
            self.stop(stop_timeout)
            raise MockStartError(f"{exc}; its stderr ends: {_last_line(self.read_stderr())}"
                                 ) from None
        for h in self.held:  # from now on every datagram to these ports is the listener's
            h.park()

    def close(self) -> None:
        """Release what the handle holds (its ports, its stderr file, the ready file's
        directory); after :meth:`stop`."""
        self.hb_sock = None
        for h in self.held:
            h.close()
        if self.stderr_file is not None:
            self.stderr_file.close()
        if self.ready_file is not None:
            shutil.rmtree(self.ready_file.parent, ignore_errors=True)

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


def _mock_env() -> dict[str, str]:
    """This environment with this checkout first on PYTHONPATH (the mock it starts is the
    code it was started from)."""
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _last_line(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return lines[-1] if lines else "nothing on stderr"


def _read_ready(path: Path) -> list[tuple[str, int]] | None:
    """The links' bound (host, port) from the mock's ready file, link 0 first; None while it
    is not there yet. MockStartError when it is there but not what the mock writes."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    try:
        links = json.loads(text)["links"]
        out = [(str(ln["listen"][0]), int(ln["listen"][1])) for ln in links]
    except (ValueError, KeyError, TypeError, IndexError) as exc:
        raise MockStartError(f"sitl-mock's ready file {path} is malformed: {exc!r}") from None
    if len(out) != 2 or not all(1 <= port <= 65535 for _, port in out):
        raise MockStartError(f"sitl-mock's ready file {path} names ports {out}, "
                             "want two bound ones")
    return out


def _wait_heartbeat(sock: socket.socket, proc: subprocess.Popen, deadline: float,
                    key: bytes | None) -> bool:
    """Read ``sock`` until a HEARTBEAT parses there (True), the process exits or ``deadline``
    (monotonic s) passes (False)."""
    sock.settimeout(0.2)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    if key is not None:
        parser.signing.secret_key = key
        parser.signing.allow_unsigned_callback = lambda _m, _i: True
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            data, _ = sock.recvfrom(65535)
        except TimeoutError:
            continue
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "HEARTBEAT":
                return True
    return False


def _start_failure(proc: subprocess.Popen, ready: Path | None, port: int,
                   timeout_s: float) -> MockStartError:
    """Why a start sent no HEARTBEAT to ``port`` within ``timeout_s``: exited before or after
    binding its links (its ready file written or not), bound none, or silent."""
    bound = ready is None or _read_ready(ready) is not None
    if proc.poll() is not None:
        when = "at start-up" if bound else "before binding its links"
        return MockStartError(f"sitl-mock exited with code {proc.returncode} {when}")
    if not bound:
        return MockStartError(f"sitl-mock bound no links (wrote no ready file) within "
                              f"{timeout_s:g} s")
    return MockStartError(f"no HEARTBEAT from sitl-mock on port {port} within {timeout_s:g} s")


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
    """Start ``python -m sitl_mock`` on loopback ports (module docstring) and return at once
    (the process is still starting: :meth:`MockHandle.wait_started` waits for it).
    ``options`` as for :func:`running_mock`. The caller stops the handle
    (:func:`stop_mock`)."""
    for bad in LAUNCHER_OPTIONS:
        if bad in options:
            raise ValueError(f"running_mock picks the ports itself; do not pass {bad!r}")
    key = load_signing_key(options["signing_key"]) if options.get("signing_key") else None
    sysid = int(options.get("sysid", int(options.get("instance", 0)) + 1))  # as --instance
    log_dir = Path(options["log"]) if options.get("log") else None
    with contextlib.ExitStack() as undo:  # what is made so far, should the start fail
        held = hold_udp_ports(2)
        for h in held:
            undo.callback(h.close)
        api_out, gcs_out = held
        api_out.park()  # nobody reads the API link here: queue nothing
        ready = Path(tempfile.mkdtemp(prefix="sitl-mock-")) / "ready.json"
        undo.callback(shutil.rmtree, ready.parent, True)
        args = [
            sys.executable, "-m", "sitl_mock",
            "--out", f"udp:127.0.0.1:{api_out.port}", "--out", f"udp:127.0.0.1:{gcs_out.port}",
            "--listen", "0", "--listen", "0", "--ready-file", str(ready),
        ] + _option_args(options)
        if log_dir is not None:  # keep the process's stderr next to its log
            log_dir.mkdir(parents=True, exist_ok=True)
            stderr_file = open(log_dir / "stderr.txt", "w+b")  # noqa: SIM115 - closed by close()
        else:
            stderr_file = tempfile.TemporaryFile()  # noqa: SIM115 - closed by close()
        undo.callback(stderr_file.close)
        proc = subprocess.Popen(args, env=_mock_env(), stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=stderr_file)
        undo.pop_all()
    return MockHandle(proc, api_out.port, gcs_out.port, 0, 0, sysid, log_dir, args, stderr_file,
                      key, gcs_out.sock, held, ready)


@contextlib.contextmanager
def running_mock(
    start_timeout: float = 15.0, stop_timeout: float = 5.0, **options: Any
) -> Iterator[MockHandle]:
    """Start ``python -m sitl_mock`` on loopback ports (module docstring), wait (at most
    ``start_timeout`` s) for its first HEARTBEAT and read the ports it bound, yield a
    :class:`MockHandle`, stop it (SIGTERM then SIGKILL) on exit.

    ``options`` are CLI options with underscores (``speed=10``, ``latency_ms=20``,
    ``wind=(1, 0, 0)``, ``param=["COM_OF_LOSS_T=2"]``, ``log="DIR"``, ``signing_key="FILE"``).
    ``out``/``listen``/``ready_file`` are chosen here and must not be given. A start that
    fails raises :class:`MockStartError` (one line) with the process stopped; its whole
    stderr is in ``log/stderr.txt`` when ``log`` is given.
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
