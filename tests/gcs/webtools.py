"""Helpers for the web view's tests: a flight with ``--web`` as a subprocess, waiting for the
server, raw HTTP requests (no client-side path normalisation), a WebSocket reader."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from mavcommon.held_ports import HeldTcpPort

ROOT = Path(__file__).resolve().parents[2]
GCS = Path(sys.executable).with_name("gcs")


#: the holders :func:`free_port` made, kept for the life of this process
_HELD: list[HeldTcpPort] = []


def free_port() -> int:
    """A 127.0.0.1 TCP port held (:mod:`mavcommon.held_ports`) until this process exits: the
    web server the test starts (here or in a ``gcs`` process) binds and listens beside the
    holder, and no other process is given the port in between."""
    held = HeldTcpPort()
    _HELD.append(held)
    return held.port


def start_flight(mission: str, out: Path, port: int, *extra: str) -> subprocess.Popen:
    """``gcs run MISSION --headless --web 127.0.0.1:PORT --out OUT --quiet EXTRA...``."""
    cmd = [
        str(GCS),
        "run",
        str(ROOT / mission),
        "--headless",
        "--web",
        f"127.0.0.1:{port}",
        "--out",
        str(out),
        "--quiet",
        *extra,
    ]
    return subprocess.Popen(
        cmd,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def start_serve(root: Path, port: int, *extra: str) -> subprocess.Popen:
    cmd = [str(GCS), "serve", str(root), "--web", f"127.0.0.1:{port}", *extra]
    return subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def raw_request(port: int, data: bytes, timeout: float = 5.0) -> tuple[int | None, bytes]:
    """Send ``data`` as is; (status code or None if the server closed without one, body)."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(data)
        chunks = []
        try:
            while True:
                c = s.recv(65536)
                if not c:
                    break
                chunks.append(c)
                if b"\r\n\r\n" in b"".join(chunks) and _complete(b"".join(chunks)):
                    break
        except (TimeoutError, ConnectionResetError):
            pass
    resp = b"".join(chunks)
    if not resp.startswith(b"HTTP/1.1 "):
        return None, resp
    head, _, body = resp.partition(b"\r\n\r\n")
    return int(head.split()[1]), body


def _complete(resp: bytes) -> bool:
    head, _, body = resp.partition(b"\r\n\r\n")
    for line in head.split(b"\r\n"):
        if line.lower().startswith(b"content-length:"):
            return len(body) >= int(line.split(b":")[1])
    return False


def get(port: int, target: str, headers: str = "", method: str = "GET") -> tuple[int | None, bytes]:
    req = f"{method} {target} HTTP/1.1\r\nHost: 127.0.0.1\r\n{headers}Connection: close\r\n\r\n"
    return raw_request(port, req.encode("latin-1"))


def wait_up(port: int, timeout_s: float = 60.0, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process ended: {proc.stderr.read() if proc.stderr else ''}")
        try:
            code, _ = get(port, "/api/info")
            if code is not None:
                return
        except OSError:
            pass
        time.sleep(0.1)
    raise AssertionError(f"web view on port {port} not up after {timeout_s} s")


def ws_messages(
    port: int, token: str | None = None, count: int = 1, timeout: float = 10.0
) -> list[dict[str, Any]]:
    """The first ``count`` messages the live WebSocket sends, parsed."""
    from websockets.sync.client import connect

    q = f"?token={token}" if token else ""
    out = []
    with connect(f"ws://127.0.0.1:{port}/ws{q}", open_timeout=timeout) as ws:
        while len(out) < count:
            out.append(json.loads(ws.recv(timeout=timeout)))
    return out
