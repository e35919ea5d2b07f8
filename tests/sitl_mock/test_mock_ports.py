"""No port number the launcher hands on is free in between (docs/mock.md, "Ports"): the holders
of :mod:`mavcommon.held_ports`, the mock's ``--listen 0`` and ``--ready-file``, and
:func:`sitl_mock.launcher.running_mock` built on both.

The flake behind them: a launcher bound port 0, read the number and closed the socket; until
the mock or the station bound it, another launcher could be given the same number, and two
mocks then sent to each other's ports ("no vehicle HEARTBEAT within 15 s", the mock's
``rejected.own_echo`` in the thousands). A port another process can bind is a port that race
can hand out, so the tests below bind every port the way a picker would and want a refusal.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mavcommon.held_ports import HeldTcpPort, HeldUdpPort, hold_udp_ports
from sitl_mock.launcher import _read_ready
from sitl_mock.testing import MavClient, MockStartError, running_mock

ROOT = Path(__file__).resolve().parents[2]


def _bind_refused(port: int, kind: int = socket.SOCK_DGRAM) -> bool:
    """Binding 127.0.0.1:``port`` without SO_REUSEADDR (as a port-0 picker, a mock's
    ``--listen`` or a plain test socket would) is refused as in use."""
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            assert exc.errno == errno.EADDRINUSE, exc
            return True
    return False


def test_a_held_udp_port_is_refused_to_pickers_and_shared_with_a_listener() -> None:
    from pymavlink import mavutil  # lazy: the dialect only for this test

    with HeldUdpPort() as held:
        assert _bind_refused(held.port)
        with contextlib.ExitStack() as stack:  # 300 port-0 picks at once: none gets it
            picks = []
            for _ in range(300):
                s = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
                s.bind(("127.0.0.1", 0))
                picks.append(s.getsockname()[1])
            assert held.port not in picks
        held.park()
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{held.port}", dialect="common")
        try:
            listener = conn.port  # pymavlink's socket, bound beside the holder
            listener.settimeout(2.0)
            held.sock.setblocking(False)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
                for i in range(50):
                    tx.sendto(b"%d" % i, ("127.0.0.1", held.port))
            got = [listener.recv(16) for _ in range(50)]
            assert got == [b"%d" % i for i in range(50)]
            with pytest.raises(BlockingIOError):
                held.sock.recv(16)  # parked: nothing for the holder
        finally:
            conn.close()
        assert _bind_refused(held.port)  # the listener left, the holder stays


def test_a_held_tcp_port_is_refused_to_pickers_and_served_beside() -> None:
    with HeldTcpPort() as held:
        assert _bind_refused(held.port, socket.SOCK_STREAM)
        with socket.socket() as srv:  # a server as uvicorn/asyncio bind one
            srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            srv.bind(("127.0.0.1", held.port))
            srv.listen(1)
            with socket.create_connection(("127.0.0.1", held.port), timeout=5):
                conn, _ = srv.accept()
                conn.close()


def test_every_port_of_a_running_mock_stays_held() -> None:
    """At start-up, while a station listens and after it left (the monitor link has no
    listener most of the time), none of the four ports can be bound by anyone else."""
    with running_mock() as mock:
        ports = [mock.api_port, mock.gcs_port, mock.api_listen_port, mock.gcs_listen_port]
        assert len(set(ports)) == 4 and all(ports)
        assert [p for p in ports if not _bind_refused(p)] == []
        with MavClient(mock.gcs_url) as c:
            assert c.wait_heartbeat().get_srcSystem() == mock.sysid
            assert [p for p in ports if not _bind_refused(p)] == []
        with MavClient(mock.api_url) as c:
            assert c.wait_heartbeat().get_srcSystem() == mock.sysid
        assert [p for p in ports if not _bind_refused(p)] == []
        assert mock.alive()
    assert [h.sock.fileno() for h in mock.held] == [-1, -1]  # freed with the mock


def test_two_mocks_started_at_once_each_talk_to_their_own_station() -> None:
    found: dict[int, tuple[list[int], int]] = {}
    errors: list[BaseException] = []

    def one(sysid: int) -> None:
        try:
            with running_mock(sysid=sysid) as mock, MavClient(mock.gcs_url) as c:
                hb = c.wait_heartbeat()
                c.drain(0.3)  # whatever else arrived: the same vehicle's
                srcs = {m.get_srcSystem() for m in c.latest.values()}
                assert srcs == {sysid}, srcs
                found[sysid] = ([mock.api_port, mock.gcs_port, mock.api_listen_port,
                                 mock.gcs_listen_port], hb.get_srcSystem())
        except BaseException as exc:  # noqa: BLE001 - re-raised in the test's thread
            errors.append(exc)

    threads = [threading.Thread(target=one, args=(sysid,)) for sysid in (1, 2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=60)
    assert not errors, errors
    assert sorted(found) == [1, 2] and all(found[s][1] == s for s in found)
    assert len(set(found[1][0] + found[2][0])) == 8


def test_the_ready_file_names_the_bound_ports(tmp_path: Path) -> None:
    ready = tmp_path / "ready.json"
    held = hold_udp_ports(2)
    try:
        for h in held:
            h.park()
        proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_mock", "--listen", "0", "--listen", "0",
             "--out", f"udp:127.0.0.1:{held[0].port}", "--out", f"udp:127.0.0.1:{held[1].port}",
             "--ready-file", str(ready), "--sysid", "7", "--duration", "60"],
            cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 30
            while not ready.exists():
                assert proc.poll() is None and time.monotonic() < deadline, "no ready file"
                time.sleep(0.05)
            doc = json.loads(ready.read_text())
            assert doc["pid"] == proc.pid and doc["sysid"] == 7
            assert [ln["kind"] for ln in doc["links"]] == ["api", "gcs"]
            assert [ln["out"] for ln in doc["links"]] == [["127.0.0.1", h.port] for h in held]
            listen = [ln["listen"] for ln in doc["links"]]
            assert all(host == "127.0.0.1" and port > 0 for host, port in listen)
            assert all(_bind_refused(port) for _, port in listen)  # the mock's own sockets
            assert _read_ready(ready) == [tuple(x) for x in listen]
            assert not list(tmp_path.glob("*.tmp"))  # renamed over, nothing left behind
        finally:
            proc.terminate()
            _, err = proc.communicate(timeout=30)
        assert f"api 127.0.0.1:{listen[0][1]}->127.0.0.1:{held[0].port}" in err
    finally:
        for h in held:
            h.close()


def test_an_unwritable_ready_file_exits_2_in_one_line(tmp_path: Path) -> None:
    with HeldUdpPort() as held:
        held.park()
        res = subprocess.run(
            [sys.executable, "-m", "sitl_mock", "--listen", "0", "--out",
             f"udp:127.0.0.1:{held.port}", "--ready-file", str(tmp_path / "no" / "r.json"),
             "--duration", "5"],
            cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sitl-mock: cannot write --ready-file: ")


def test_a_mock_that_binds_nothing_says_why_in_one_line() -> None:
    # 192.0.2.1 (TEST-NET-1) is no address of this machine: the mock cannot bind its links
    with pytest.raises(MockStartError) as exc, running_mock(bind="192.0.2.1"):
        pass
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith("sitl-mock exited with code 2 before binding its links")
    assert "cannot open link sockets" in msg


def test_a_malformed_ready_file_is_named(tmp_path: Path) -> None:
    path = tmp_path / "ready.json"
    assert _read_ready(path) is None  # not there yet
    for text in ("{", json.dumps({"links": [{"listen": ["127.0.0.1", 0]}] * 2}),
                 json.dumps({"pid": os.getpid()})):
        path.write_text(text)
        with pytest.raises(MockStartError, match="ready file"):
            _read_ready(path)


@pytest.mark.parametrize("option", ["out", "listen", "ready_file"])
def test_the_launcher_keeps_its_options(option: str) -> None:
    with pytest.raises(ValueError, match="picks the ports itself"), running_mock(**{option: "1"}):
        pass
