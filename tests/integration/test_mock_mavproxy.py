"""sitl-mock flown by the real MAVProxy (PyPI ``MAVProxy``, console mode, no GUI) over loopback.

MAVProxy runs as a subprocess on the mock's GCS link, reading commands from its stdin (as a
user would type them) and printing to stdout, which a thread collects. The test drives it like
an operator: wait for the vehicle, read/set parameters, arm, take off, change modes, land, and
checks both what MAVProxy printed and what the mock logged (state.csv, summary.json and the
frames it received in traffic.tlog). A second test checks MAVLink 2 signing interop with
MAVProxy's ``signing setup <passphrase>`` (key = SHA-256 of the passphrase).

Known MAVProxy limitation (1.8.75 with pymavlink 2.4.50): ``mode NAME`` on a PX4 vehicle
fails with "required argument is not a float" (MAVProxy passes pymavlink's px4_map tuple to
``set_mode``), so mode changes here use MAVProxy's generic ``long DO_SET_MODE 1 MAIN SUB``.
"""

from __future__ import annotations

import contextlib
import csv
import ipaddress
import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import MAVProxy  # noqa: F401  (dev extra; a missing install fails loudly)
import pytest

from sitl_mock.testing import MavClient, running_mock

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SPEED = 4.0
#: MAVProxy modules loaded (its defaults minus terrain/adsb/ftp/... that are not needed here).
MODULES = "log,signing,param,arm,mode,cmdlong,misc,wp"
PX4_AUTOPILOT = 12
MAIN_POSCTL, MAIN_AUTO = 3, 4
SUB_LAND = 6
CMD_NAV_TAKEOFF, CMD_DO_SET_MODE, CMD_ARM_DISARM = 22, 176, 400
MAVPROXY_SYSID = 255


def _mavproxy_script() -> Path:
    """The ``mavproxy.py`` entry point installed next to this interpreter."""
    path = Path(sys.executable).parent / "mavproxy.py"
    if not path.exists():
        pytest.fail(f"MAVProxy is importable but {path} is missing")
    return path


def _socket_inodes(pid: int) -> set[str]:
    inodes = set()
    fd_dir = Path(f"/proc/{pid}/fd")
    for fd in fd_dir.iterdir():
        with contextlib.suppress(OSError):
            target = os.readlink(fd)
            if target.startswith("socket:["):
                inodes.add(target[len("socket:["):-1])
    return inodes


def _hex_ip(text: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    """Address of /proc/net/{udp,tcp}[6] ``local_address`` hex (host byte order words)."""
    raw = bytes.fromhex(text)
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
    return ipaddress.ip_address(words)


def inet_local_addresses(pid: int) -> list[tuple[str, str, int]]:
    """(proto, local IP, port) of every UDP/TCP socket the process ``pid`` holds (Linux)."""
    inodes = _socket_inodes(pid)
    found = []
    for proto in ("udp", "udp6", "tcp", "tcp6"):
        path = Path(f"/proc/{pid}/net/{proto}")
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            cols = line.split()
            if len(cols) > 9 and cols[9] in inodes:
                ip_hex, port_hex = cols[1].split(":")
                found.append((proto, str(_hex_ip(ip_hex)), int(port_hex, 16)))
    return found


class MavProxy:
    """``mavproxy.py`` subprocess: commands go to its stdin, stdout lines are collected.

    ``workdir`` is its cwd, $HOME and ``--state-basedir`` (logs land in
    ``workdir/<aircraft>/logs``); no ``--out``, so it opens no outputs of its own.
    """

    def __init__(self, master_url: str, workdir: Path, aircraft: str = "mock") -> None:
        workdir.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ)
        env.pop("DISPLAY", None)  # console only, no wx GUI
        env.update(HOME=str(workdir), PYTHONUNBUFFERED="1", MAVLINK20="1")
        self.args = [
            sys.executable, str(_mavproxy_script()), f"--master={master_url}", "--mav20",
            f"--state-basedir={workdir}", f"--aircraft={aircraft}",
            f"--default-modules={MODULES}",
        ]
        self.log_dir = workdir / aircraft / "logs"
        self.proc = subprocess.Popen(
            self.args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            cwd=workdir, env=env, text=True, bufsize=1, start_new_session=True,
        )
        self.lines: list[str] = []
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._cursor = 0
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in iter(self.proc.stdout.readline, ""):
            self._queue.put(line.rstrip("\n"))
        self._queue.put(None)

    def _collect(self, timeout: float) -> bool:
        """Move at most one line into :attr:`lines`; False when the output has ended."""
        try:
            line = self._queue.get(timeout=timeout)
        except queue.Empty:
            return True
        if line is None:
            self._queue.put(None)
            return False
        self.lines.append(line)
        return True

    @property
    def output(self) -> str:
        while self._collect(0.0) and not self._queue.empty():
            pass
        return "\n".join(self.lines)

    def send(self, command: str) -> None:
        """Type one command line; later :meth:`expect` calls only look at newer output."""
        self.output  # noqa: B018 - drain what is already printed
        self._cursor = len(self.lines)
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout: float = 15.0) -> re.Match[str]:
        """First output line (since the last :meth:`send`) matching regex ``pattern``."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        i = self._cursor
        while True:
            while i < len(self.lines):
                m = rx.search(self.lines[i])
                i += 1
                if m:
                    return m
            left = deadline - time.monotonic()
            if left <= 0 or not self._collect(min(left, 0.2)) and i >= len(self.lines):
                tail = "\n".join(self.lines[-40:])
                raise AssertionError(
                    f"MAVProxy printed no line matching {pattern!r} within {timeout} s "
                    f"(exit code {self.proc.poll()}); last output:\n{tail}"
                )

    def fetch_param(self, name: str, until: float, timeout: float = 10.0) -> float:
        """``param fetch NAME`` (re-read from the vehicle) until it reads ``until``; last value."""
        deadline = time.monotonic() + timeout
        while True:
            self.send(f"param fetch {name}")
            value = float(self.expect(rf"{name} = (\S+)").group(1))
            if abs(value - until) < 1e-5 or time.monotonic() > deadline:
                return value
            time.sleep(0.3)

    def seen(self, pattern: str) -> bool:
        """Any output line since the last :meth:`send` matching ``pattern`` (no waiting)."""
        self.output  # noqa: B018
        rx = re.compile(pattern)
        return any(rx.search(line) for line in self.lines[self._cursor:])

    def close(self) -> None:
        """SIGTERM the whole process group, SIGKILL after 5 s."""
        if self.proc.poll() is None:
            with contextlib.suppress(OSError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(OSError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5)
        with contextlib.suppress(OSError):
            if self.proc.stdin is not None:
                self.proc.stdin.close()
        self._reader.join(timeout=5)

    def __enter__(self) -> MavProxy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _received_from_mavproxy(tlog: Path) -> list:
    """Messages in the mock's traffic log that MAVProxy (sysid 255) sent."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog), dialect="common", robust_parsing=True)
    out = []
    try:
        while True:
            m = log.recv_match()
            if m is None:
                return out
            if m.get_type() != "BAD_DATA" and m.get_srcSystem() == MAVPROXY_SYSID:
                out.append(m)
    finally:
        log.close()


def _signature_valid(frame: bytes, key: bytes) -> bool:
    """True if the raw MAVLink 2 ``frame`` is signed and its signature checks with ``key``."""
    from pymavlink.dialects.v20 import common as mavlink

    parser = mavlink.MAVLink(None)
    parser.signing.secret_key = key
    parser.signing.allow_unsigned_callback = lambda _mav, _msg_id: False
    try:
        msgs = parser.parse_buffer(bytes(frame)) or []
    except mavlink.MAVError:
        return False
    return len(msgs) == 1 and msgs[0].get_signed()


def test_mavproxy_flies_the_mock(tmp_path: Path) -> None:
    mock_log = tmp_path / "mock"
    with running_mock(speed=SPEED, log=str(mock_log), param=["MPC_TKO_SPEED=2.5"]) as mock, \
            MavProxy(mock.gcs_url, tmp_path / "mavproxy") as mp:
        mp.expect(r"Detected vehicle 1:1", timeout=20)
        # modes by PX4 name, from the HEARTBEAT custom_mode (prompt / "Mode ..." line)
        mp.expect(r"Mode LOITER")
        mp.expect(r"Received \d+ parameters", timeout=20)  # its automatic param fetch

        mp.send("status HEARTBEAT")  # MAVProxy's view: a quadrotor (type 2) running PX4 (12)
        hb = mp.expect(r"HEARTBEAT \{type : (\d+), autopilot : (\d+)")
        assert (int(hb.group(1)), int(hb.group(2))) == (2, PX4_AUTOPILOT)

        # --- only loopback sockets, no outputs of its own
        addrs = inet_local_addresses(mp.proc.pid)
        assert addrs, "found no MAVProxy socket"
        assert all(ipaddress.ip_address(ip).is_loopback for _, ip, _ in addrs), addrs

        # --- parameters: read a value the mock was started with, set one that shapes the flight
        mp.send("param show MPC_TKO_SPEED")
        assert float(mp.expect(r"MPC_TKO_SPEED\s+(\S+)").group(1)) == pytest.approx(2.5)
        mp.send("param set MIS_TAKEOFF_ALT 3.5")  # queued and sent by MAVProxy, silently
        assert mp.fetch_param("MIS_TAKEOFF_ALT", until=3.5) == pytest.approx(3.5)

        # --- arm, take off (MAVProxy's takeoff: param7 = 3 < home AMSL -> MIS_TAKEOFF_ALT)
        mp.send("arm throttle")
        mp.expect(r"COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED")
        mp.expect(r"^ARMED")
        mp.send("takeoff 3")
        mp.expect(r"COMMAND_ACK: NAV_TAKEOFF: ACCEPTED")
        mp.expect(r"Mode TAKEOFF")
        mp.expect(r"AP: Takeoff complete", timeout=20)
        mp.expect(r"Mode LOITER")

        # --- mode changes by PX4 custom mode (main, sub)
        mp.send(f"long DO_SET_MODE 1 {MAIN_POSCTL} 0")
        mp.expect(r"COMMAND_ACK: DO_SET_MODE: ACCEPTED")
        # MAVProxy's prompt is the mode of the vehicle's HEARTBEAT (1 Hz, as PX4's)
        mp.expect(r"POSCTL> ")
        mp.send(f"long DO_SET_MODE 1 {MAIN_AUTO} {SUB_LAND}")
        mp.expect(r"LAND> ")
        mp.expect(r"AP: Landing detected", timeout=30)
        mp.expect(r"^DISARMED", timeout=20)  # PX4-style auto-disarm after landing
        mavproxy_text = mp.output

    # --- what the mock saw
    summary = json.loads((mock_log / "summary.json").read_text())
    assert summary["arms"] == 1 and summary["disarms"] == 1, summary
    assert summary["final"]["armed"] is False
    assert summary["final"]["state_enu_flu"][2] == pytest.approx(0.0, abs=0.03)
    assert summary["rejected"].get("handler_errors", 0) == 0, summary["rejected"]

    with open(mock_log / "state.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    heights = [float(r["z"]) for r in rows]
    # the take-off went to the altitude MAVProxy set (the vehicle then holds it)
    assert max(heights) == pytest.approx(3.5, abs=0.15)
    modes: list[str] = []
    for r in rows:
        if r["armed"] == "1" and (not modes or modes[-1] != r["mode"]):
            modes.append(r["mode"])
    assert modes == ["AUTO.LOITER", "AUTO.TAKEOFF", "AUTO.LOITER", "POSCTL", "AUTO.LAND"], modes
    climb = [r for r in rows if r["mode"] == "AUTO.TAKEOFF"]
    assert max(float(r["w"]) for r in climb) <= 2.5 + 1e-3  # MPC_TKO_SPEED read back above

    sent = _received_from_mavproxy(mock_log / "traffic.tlog")
    commands = [int(m.command) for m in sent if m.get_type() == "COMMAND_LONG"]
    for cmd in (CMD_ARM_DISARM, CMD_NAV_TAKEOFF, CMD_DO_SET_MODE):
        assert cmd in commands, (cmd, commands)
    assert any(m.get_type() == "PARAM_SET" for m in sent)
    assert any(m.get_type() == "HEARTBEAT" and m.type == 6 for m in sent)  # MAV_TYPE_GCS

    # MAVProxy's own telemetry log went under tmp_path
    tlogs = list((tmp_path / "mavproxy").rglob("flight.tlog"))
    assert tlogs and tlogs[0].stat().st_size > 0, mavproxy_text[-2000:]


def test_mavproxy_signing_interop(tmp_path: Path) -> None:
    passphrase = "mavproxy-interop-key"
    key_file = tmp_path / "signing.key"
    key_file.write_text(passphrase + "\n")
    mock_log = tmp_path / "mock"
    from mavcommon.signing import key_from_passphrase

    with running_mock(speed=SPEED, log=str(mock_log), signing_key=str(key_file),
                      param=["COM_DISARM_PRFLT=60"]) as mock, \
            MavClient(mock.api_url, key=key_from_passphrase(passphrase)) as watcher, \
            MavProxy(mock.gcs_url, tmp_path / "mavproxy") as mp:
        mp.expect(r"Detected vehicle 1:1", timeout=20)
        watcher.wait_heartbeat()

        # unsigned: the mock must refuse the command (no ACK, stays disarmed)
        mp.send("arm throttle")
        end = time.monotonic() + 3.0  # 12 s simulated: several HEARTBEATs
        beats = 0
        while time.monotonic() < end:
            m = watcher.pump(0.2)
            if m is not None and m.get_type() == "HEARTBEAT" and m.autopilot == PX4_AUTOPILOT:
                beats += 1
                assert not m.base_mode & 0x80, "vehicle armed by an unsigned command"
        assert beats >= 3
        assert not mp.seen(r"COMPONENT_ARM_DISARM|^ARMED"), mp.output[-2000:]

        # MAVProxy's signing setup: same passphrase -> same key -> commands accepted
        mp.send(f"signing setup {passphrase}")
        mp.expect(r"Setup signing key")
        mp.send("arm throttle")
        mp.expect(r"COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED")
        mp.expect(r"^ARMED")
        watcher.wait("HEARTBEAT", lambda m: m.autopilot == PX4_AUTOPILOT
                     and bool(m.base_mode & 0x80), timeout=10)
        mp.send("disarm")
        mp.expect(r"^DISARMED")

    summary = json.loads((mock_log / "summary.json").read_text())
    assert summary["arms"] == 1, summary
    assert summary["signing_rejections"].get("unsigned", 0) >= 1, summary["signing_rejections"]
    sent = _received_from_mavproxy(mock_log / "traffic.tlog")
    signed_cmds = [m for m in sent if m.get_type() == "COMMAND_LONG"
                   and int(m.command) == CMD_ARM_DISARM]
    # the two ARM/DISARM commands the mock accepted from MAVProxy carry a valid signature
    assert len(signed_cmds) == 2
    assert all(_signature_valid(m.get_msgbuf(), key_from_passphrase(passphrase))
               for m in signed_cmds)
