"""The web view is read-only and survives bad input (gcs.web.app, gcs.web.server): only GET,
no path out of the run folder, oversized requests, malformed WebSocket frames and a flood of
connections refused, the token enforced — each time the server stays up. The last test does
all of it during a lockstep flight and finds the flight identical to one flown without."""

from __future__ import annotations

import base64
import json
import os
import random
import socket
import struct
import time
from pathlib import Path

import numpy as np
import pytest
from webtools import ROOT, free_port, get, raw_request, start_flight, wait_up, ws_messages

from gcs.engine import FlightSession
from gcs.mission import load_mission
from gcs.web.app import build_app, token_ok
from gcs.web.feed import LiveFeed, Vehicle
from gcs.web.server import Bind, WebError, WebServer, check_bind, parse_address

MISSION = "missions/paper_obstacle.toml"


@pytest.fixture
def runs(tmp_path: Path) -> Path:
    """runs/ with one run directory (summary, report, a PNG); a secret beside it."""
    root = tmp_path / "runs"
    run = root / "20260101T000000Z_demo"
    run.mkdir(parents=True)
    (run / "summary.json").write_text('{"mission": "demo", "result": "completed"}')
    (run / "report.md").write_text("# report\n")
    (run / "plot.png").write_bytes(b"\x89PNG fake")
    (tmp_path / "secret.png").write_bytes(b"SECRET-OUTSIDE")
    (root / "escape").symlink_to(tmp_path)
    return root


def _serve(tmp_path: Path, runs: Path, token: str | None = None, max_clients: int = 4):
    session = FlightSession(load_mission(ROOT / MISSION), "udpin:127.0.0.1:9", tmp_path / "live")
    feed = LiveFeed(lambda: {"demo": Vehicle(session, np.zeros(3))})
    feed.start()
    server = WebServer(
        build_app(feed, runs, token=token, max_clients=max_clients),
        Bind("127.0.0.1", 0, token),  # port 0: the server binds the kernel's pick itself
        max_connections=32,
    )
    server.start()
    return server, feed, session


@pytest.fixture
def server(tmp_path: Path, runs: Path):
    srv, feed, session = _serve(tmp_path, runs)
    yield srv
    srv.stop()
    feed.stop()
    session.close()


def _up(port: int) -> None:
    """The server still answers a plain GET."""
    code, body = get(port, "/api/info")
    assert code == 200 and b'"live":true' in body


def test_port_0_is_bound_before_its_number_is_handed_on(server: WebServer) -> None:
    port = server.bind.port
    assert port != 0 and server.url.startswith(f"http://127.0.0.1:{port}/")
    with socket.socket() as other, pytest.raises(OSError):
        other.bind(("127.0.0.1", port))  # nobody else can be given it
    _up(port)


def test_only_get_and_head(server: WebServer) -> None:
    port = server.bind.port
    for method in ("POST", "PUT", "DELETE", "PATCH", "OPTIONS", "TRACE"):
        for target in ("/", "/api/runs", "/ws", "/runs/20260101T000000Z_demo/report.md"):
            code, _ = get(port, target, method=method)
            assert code == 405, (method, target, code)
    assert get(port, "/", method="HEAD")[0] == 200
    _up(port)


def _tree(root: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``root``: (size, mtime ns), symlinks not followed."""
    return {
        str(p.relative_to(root)): (p.lstat().st_size, p.lstat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
    }


def test_no_route_changes_a_file(server: WebServer, runs: Path, tmp_path: Path) -> None:
    """Every route, asked every way (GET, HEAD, the refused methods, bodies, the WebSocket
    with text): the files under the run folder, and the one beside it, are as they were."""
    port = server.bind.port
    secret = tmp_path / "secret.png"
    before = (_tree(runs), secret.stat().st_mtime_ns, secret.read_bytes())
    run = "20260101T000000Z_demo"
    targets = [
        "/",
        "/api/info",
        "/api/runs",
        f"/api/run/{run}",
        f"/api/replay/{run}",
        f"/runs/{run}/plot.png",
        f"/runs/{run}/report.md",
        f"/runs/{run}/summary.json",
        "/static/app.js",
    ]
    for target in targets:
        for method in ("GET", "HEAD", "POST", "PUT", "DELETE", "PATCH"):
            get(port, target, method=method)
        raw_request(
            port,
            f"PUT {target} HTTP/1.1\r\nHost: x\r\nContent-Length: 5\r\n"
            f"Connection: close\r\n\r\nhello".encode(),
        )
    from websockets.sync.client import connect

    with connect(f"ws://127.0.0.1:{port}/ws") as ws:
        ws.recv(timeout=10)
        ws.send('{"write": "summary.json"}')
    assert (_tree(runs), secret.stat().st_mtime_ns, secret.read_bytes()) == before
    _up(port)


def test_path_traversal_refused(server: WebServer, runs: Path) -> None:
    port = server.bind.port
    good = "/runs/20260101T000000Z_demo/plot.png"
    assert get(port, good) == (200, b"\x89PNG fake")
    for target in (
        "/runs/../secret.png",
        "/runs/..%2Fsecret.png",
        "/runs/%2e%2e/secret.png",
        "/runs/20260101T000000Z_demo/../../secret.png",
        "/runs/%2E%2E%2Fsecret.png",
        "/runs/escape/secret.png",
        "/runs//etc/passwd",
        "/runs/%2Fetc%2Fpasswd",
        "/api/run/..",
        "/api/run/%2e%2e",
        "/api/replay/../..",
        "/runs/.%2e/secret.png",
        "/runs/20260101T000000Z_demo/%00.png",
        "/runs/..\\secret.png",
    ):
        code, body = get(port, target)
        assert code in (400, 404), (target, code)
        assert b"SECRET" not in body and b"root:" not in body, target
    _up(port)


def test_oversized_requests_refused(server: WebServer) -> None:
    port = server.bind.port
    assert get(port, "/api/runs?x=" + "a" * 5000)[0] == 414
    big_header = "X-Big: " + "b" * 40000 + "\r\n"
    code, _ = get(port, "/", headers=big_header)
    assert code in (None, 400, 413, 431)
    code, _ = raw_request(
        port,
        b"GET / HTTP/1.1\r\nHost: x\r\nContent-Length: 100000\r\n"
        b"Connection: close\r\n\r\n" + b"z" * 1000,
    )
    assert code == 413
    code, _ = raw_request(
        port,
        b"GET / HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n"
        b"Connection: close\r\n\r\n5\r\nhello\r\n0\r\n\r\n",
    )
    assert code == 413
    _up(port)


def _ws_handshake(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            f"Sec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(4096)
    assert head.startswith(b"HTTP/1.1 101"), head[:80]
    return s


def _closed_by_server(s: socket.socket, timeout_s: float = 10.0) -> bool:
    s.settimeout(timeout_s)
    try:
        while s.recv(65536):
            pass
        return True
    except ConnectionResetError:
        return True
    except TimeoutError:
        return False


_RNG = random.Random(27)  # fixed: the same frames every run and in every xdist worker


def _masked(opcode: int, payload: bytes, fin: bool = True, rsv: int = 0) -> bytes:
    mask = _RNG.randbytes(4)
    b0 = (0x80 if fin else 0) | rsv | opcode
    n = len(payload)
    if n < 126:
        head = struct.pack("!BB", b0, 0x80 | n)
    elif n < 65536:
        head = struct.pack("!BBH", b0, 0x80 | 126, n)
    else:
        head = struct.pack("!BBQ", b0, 0x80 | 127, n)
    return head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(payload))


@pytest.mark.parametrize(
    "frame",
    [
        b"\x81\x05hello",  # unmasked client frame
        _masked(0x3, b"reserved opcode"),
        _masked(0x1, b"rsv bits", rsv=0x40),
        _masked(0x1, b"\xff\xfe not utf-8"),
        _masked(0x9, b"p" * 200),  # a control frame longer than 125 bytes
        _masked(0x1, b"x" * 10000),  # above ws_max_size
        b"\x00\xff" + _RNG.randbytes(64),  # noise
    ],
    ids=["unmasked", "reserved-opcode", "rsv-bits", "not-utf8", "long-control", "oversized",
         "noise"],
)
def test_malformed_websocket_frames_refused(server: WebServer, frame: bytes) -> None:
    port = server.bind.port
    s = _ws_handshake(port)
    s.sendall(frame)
    assert _closed_by_server(s), "the server kept a connection that sent a malformed frame"
    s.close()
    assert ws_messages(port)[0]["type"] == "init"  # the next page is served
    _up(port)


def test_text_from_a_page_is_ignored(server: WebServer) -> None:
    from websockets.sync.client import connect

    with connect(f"ws://127.0.0.1:{server.bind.port}/ws") as ws:
        assert '"type": "init"' in ws.recv(timeout=10)
        ws.send('{"command": "arm"}')
        ws.send("not json at all")
        # still fed, nothing done; a page that connected before the feed's first poll is sent
        # the whole state again once its vehicle appears (an "init"), then frames
        deadline = time.monotonic() + 10
        kinds = []
        while time.monotonic() < deadline and "frame" not in kinds:
            kinds.append(json.loads(ws.recv(timeout=10))["type"])
        assert kinds[-1] == "frame" and set(kinds) <= {"init", "frame"}, kinds


def test_connection_flood_refused_and_survived(server: WebServer) -> None:
    port = server.bind.port
    socks = []
    for i in range(300):
        s = socket.create_connection(("127.0.0.1", port), timeout=5)
        if i % 2:
            s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n")  # a head never finished
        socks.append(s)
    refused = 0
    for _ in range(5):
        code, _ = get(port, "/api/info")
        refused += code in (None, 503)
    assert refused, "300 open connections and a 32-connection cap, yet nothing was refused"
    for s in socks:
        s.close()
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and get(port, "/api/info")[0] != 200:
        time.sleep(0.2)
    _up(port)


def test_websocket_pages_capped(server: WebServer) -> None:
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    url = f"ws://127.0.0.1:{server.bind.port}/ws"
    pages = [connect(url, max_size=None) for _ in range(4)]
    for p in pages:
        assert '"init"' in p.recv(timeout=10)
    extra = connect(url)
    with pytest.raises(ConnectionClosed) as info:
        extra.recv(timeout=10)
    assert info.value.rcvd is not None and info.value.rcvd.code == 1013
    pages.pop().close()
    time.sleep(0.3)
    with connect(url) as again:
        assert '"init"' in again.recv(timeout=10)
    for p in pages:
        p.close()


def test_token_refused_when_wrong(tmp_path: Path, runs: Path) -> None:
    from websockets.exceptions import InvalidStatus

    srv, feed, session = _serve(tmp_path, runs, token="s3cret-token")
    port = srv.bind.port
    try:
        for target in ("/", "/api/runs", "/api/info", "/runs/20260101T000000Z_demo/plot.png"):
            assert get(port, target)[0] == 401
            assert get(port, target + "?token=wrong")[0] == 401
            assert get(port, target + "?token=s3cret-token")[0] == 200
        assert get(port, "/api/runs", headers="X-GCS-Token: s3cret-token\r\n")[0] == 200
        assert get(port, "/api/runs", headers="X-GCS-Token: s3cret-tokeX\r\n")[0] == 401
        with pytest.raises(InvalidStatus):
            ws_messages(port, token="wrong")
        assert ws_messages(port, token="s3cret-token")[0]["type"] == "init"
    finally:
        srv.stop()
        feed.stop()
        session.close()


def test_bind_rules() -> None:
    assert parse_address("8080") == ("127.0.0.1", 8080)
    assert parse_address("0.0.0.0:81") == ("0.0.0.0", 81)
    assert parse_address("[::1]:82") == ("::1", 82)
    for bad in ("x", "1.2.3.4:99999", "host:"):
        with pytest.raises(WebError):
            parse_address(bad)
    assert check_bind("127.0.0.1", 80, public=False, token=None).token is None
    with pytest.raises(WebError, match="--web-public"):
        check_bind("0.0.0.0", 80, public=False, token="t")
    generated = check_bind("0.0.0.0", 80, public=True, token=None).token
    assert generated and len(generated) >= 24
    assert check_bind("192.168.1.5", 80, public=True, token="mine").token == "mine"
    assert token_ok(None, None) and token_ok("a", "a")
    assert not token_ok("a", None) and not token_ok("a", "b") and not token_ok("a", "")


@pytest.mark.cpu_paced
def test_public_address_needs_the_flag(tmp_path: Path) -> None:
    import subprocess

    from webtools import GCS

    res = subprocess.run(
        [
            str(GCS),
            "run",
            str(ROOT / MISSION),
            "--headless",
            "--lockstep",
            "--web",
            "0.0.0.0:8000",
            "--out",
            str(tmp_path / "run2"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert res.returncode == 2 and "--web-public" in res.stderr
    assert not (tmp_path / "run2").exists()  # nothing was started


@pytest.mark.cpu_paced
@pytest.mark.integration
def test_a_web_view_that_cannot_start_does_not_stop_the_flight(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = start_flight(MISSION, tmp_path / "run", port, "--lockstep")
        out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert "flying without the web view" in err


@pytest.mark.cpu_paced
@pytest.mark.integration
def test_abuse_during_a_flight_leaves_it_untouched(tmp_path: Path, lockstep_flight) -> None:
    """Everything above at a live server while a lockstep flight flies: the flight is the
    same, message for message, as one flown with no web view at all."""
    port = free_port()
    proc = start_flight(MISSION, tmp_path / "abused", port, "--lockstep")
    wait_up(port, proc=proc)
    for method in ("POST", "PUT", "DELETE"):
        assert get(port, "/", method=method)[0] == 405
    assert get(port, "/runs/../../etc/passwd")[0] == 404
    assert get(port, "/api/runs?x=" + "a" * 5000)[0] == 414
    s = _ws_handshake(port)
    s.sendall(_masked(0x3, b"junk"))
    assert _closed_by_server(s)
    flood = [socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(100)]
    for f in flood:
        f.close()
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    plain = lockstep_flight(MISSION, name="plain")
    from gcs.testing import compare_flights

    assert compare_flights(tmp_path / "abused", plain.run_dir) == []


def test_a_page_that_stops_reading_is_dropped(session_feed, monkeypatch) -> None:
    """A send that does not complete within SEND_TIMEOUT_S ends that page's connection (its
    slot freed); nothing else waits for it."""
    import asyncio

    from gcs.web import app as app_mod
    from gcs.web.app import LiveSocket

    monkeypatch.setattr(app_mod, "SEND_TIMEOUT_S", 0.3)

    class StuckPage:
        closed = False

        async def accept(self) -> None:
            return None

        async def receive(self) -> dict:
            await asyncio.Event().wait()  # says nothing, never leaves
            return {}

        async def send_text(self, text: str) -> None:
            await asyncio.Event().wait()  # the socket's buffer is full for good

        async def close(self, code: int = 1000) -> None:
            self.closed = True

    live = LiveSocket(session_feed, max_clients=2)
    page = StuckPage()

    async def run() -> float:
        t0 = asyncio.get_running_loop().time()
        await asyncio.wait_for(live.endpoint(page), 5.0)
        return asyncio.get_running_loop().time() - t0

    took = asyncio.run(run())
    assert took < 2.0 and page.closed and live.clients == 0


def test_the_last_frame_is_waited_for_until_each_page_has_it(session_feed, monkeypatch) -> None:
    """LiveSocket.caught_up (what serving() waits on before the server stops): false while a
    connected page has not been sent the feed's newest frame, true once it has, and true
    again once a page whose send never completes is dropped."""
    import asyncio

    from gcs.web import app as app_mod
    from gcs.web.app import LiveSocket

    monkeypatch.setattr(app_mod, "SEND_TIMEOUT_S", 0.3)

    class Page:
        def __init__(self, stuck: bool) -> None:
            self.stuck, self.got = stuck, []

        async def accept(self) -> None:
            return None

        async def receive(self) -> dict:
            await asyncio.Event().wait()
            return {}

        async def send_text(self, text: str) -> None:
            if self.stuck and self.got:
                await asyncio.Event().wait()  # takes the init, then never another frame
            await asyncio.sleep(0.01)
            self.got.append(json.loads(text))

        async def close(self, code: int = 1000) -> None:
            return None

    live = LiveSocket(session_feed, max_clients=4)

    async def run() -> tuple[list[bool], Page]:
        seen = []
        ok = Page(stuck=False)
        task = asyncio.create_task(live.endpoint(ok))
        await asyncio.sleep(0.2)
        seen.append(live.caught_up(session_feed.seq))  # init sent: caught up
        session_feed.poll()  # a new frame nobody has yet
        seen.append(live.caught_up(session_feed.seq))
        await asyncio.sleep(0.3)
        seen.append(live.caught_up(session_feed.seq))  # sent by the page's next poll
        stuck = Page(stuck=True)
        task2 = asyncio.create_task(live.endpoint(stuck))
        await asyncio.sleep(0.1)
        session_feed.poll()
        await asyncio.sleep(0.15)
        seen.append(live.caught_up(session_feed.seq))  # the stuck page holds it back
        await asyncio.sleep(0.6)
        seen.append(live.caught_up(session_feed.seq))  # dropped after SEND_TIMEOUT_S
        seen.append(live.clients == 1)
        task.cancel()
        await asyncio.gather(task, task2, return_exceptions=True)
        return seen, ok

    seen, ok = asyncio.run(run())
    assert seen == [True, False, True, False, True, True], seen
    assert ok.got[-1]["seq"] == session_feed.seq


@pytest.fixture
def session_feed(tmp_path: Path):
    session = FlightSession(load_mission(ROOT / MISSION), "udpin:127.0.0.1:9", tmp_path / "s")
    feed = LiveFeed(lambda: {"demo": Vehicle(session, np.zeros(3))})
    feed.poll()
    yield feed
    session.close()


@pytest.mark.integration
def test_a_server_that_fails_mid_flight_leaves_the_flight_as_it_was(
    tmp_path: Path, lockstep_flight
) -> None:
    """The web server's event loop raises while the vehicle is tracking (a page connected):
    only the server ends (WebServer.failed says why); the flight, in the same process,
    completes and is the same, message for message, as one flown with no web view."""
    import threading

    from gcs.bundled_mock import bundled_mock
    from gcs.engine.headless import run_mission
    from gcs.testing import compare_flights
    from gcs.web.live import serving, session_sources, web_options

    path = (ROOT / MISSION).resolve()
    m = load_mission(path)
    out = tmp_path / "crashed"
    holder: dict = {}
    said: list[str] = []
    crash = threading.Event()
    opts = web_options(f"127.0.0.1:{free_port()}", runs_root=tmp_path)
    with (
        bundled_mock(
            path,
            1.0,
            log_dir=out / "mock",
            options={"seed": "0", "lockstep": True},
            max_wall_s=600.0,
        ) as mock,
        serving(opts, session_sources(lambda: holder.get("s")), say=said.append) as srv,
    ):
        assert srv is not None and srv.alive
        ticking = srv.server.on_tick

        async def on_tick(counter: int) -> bool:
            if crash.is_set():
                raise RuntimeError("the web server's loop failed (test)")
            return await ticking(counter)

        srv.server.on_tick = on_tick
        page = _ws_handshake(opts.bind.port)

        def crash_when_tracking() -> None:
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                s = holder.get("s")
                if s is not None and s.snapshot().phase == "tracking":
                    crash.set()
                    return
                time.sleep(0.01)

        watcher = threading.Thread(target=crash_when_tracking, daemon=True)
        watcher.start()
        res = run_mission(
            m, mock.gcs_url, out, lockstep=True, on_session=lambda s: holder.__setitem__("s", s)
        )
        watcher.join(timeout=5)
        assert crash.is_set(), "the flight never tracked"
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and srv.alive:
            time.sleep(0.05)
        assert not srv.alive and "failed (test)" in srv.failed
        page.close()
    assert res.exit_code == 0, res.reason
    assert compare_flights(out, lockstep_flight(MISSION, name="plain").run_dir) == []
