"""What watching a flight in the web view costs the control loop: missed control periods.

    python benchmarks/web_watchers.py [--station run|fly] [--speed K] [--runs N]
                                      [--watch none,web,readers,browsers] [--json FILE]

Flies ``--mission`` (default missions/paper_obstacle.toml, 432 control periods of 50 ms
when none is missed) once per watcher set and run, and prints summary.json's
``missed_periods`` and ``steps`` and control.csv's wall age of the state each step used
(``age_wall_s``, median and p99: how late the loop acted on what the vehicle sent):

* ``none``: no ``--web``; ``web``: ``--web``, no page;
* ``readers``: five WebSocket readers taking every frame (in a process of their own) and one
  that completes the handshake and never reads (a stuck browser);
* ``browsers``: five headless Debian chromium processes with the page open (Playwright, in a
  process of its own) and the stuck reader.

``--station run``: ``gcs run --headless`` (the server in the station's process, beside the
loop). ``--station fly``: the terminal station (``gcs fly``'s app under Textual's headless
driver, in this process, which then also serves the page), flown by its keys: connect, take
off, start; the plan lands; quit. Its loop runs in the station's session process.

A benchmark, not a test: it asserts nothing; the figures and the machine go to docs/web.md.
Every process it starts it ends, by its own handle; every wait has a timeout.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import contextlib
import csv
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from mavcommon.held_ports import HeldTcpPort

ROOT = Path(__file__).resolve().parents[1]
GCS = Path(sys.executable).with_name("gcs")
CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
WATCH = ("none", "web", "readers", "browsers")


#: the holders :func:`free_port` made, kept for the life of this process
_HELD: list[HeldTcpPort] = []


def free_port() -> int:
    """A 127.0.0.1 TCP port held (mavcommon.held_ports) while this process runs: the web
    server binds and listens beside the holder, no other process is given the port."""
    held = HeldTcpPort()
    _HELD.append(held)
    return held.port


def wait_up(port: int, timeout_s: float, alive: Callable[[], bool] = lambda: True) -> None:
    """Until ``GET /api/info`` answers on 127.0.0.1:``port`` (AssertionError after the time
    or once ``alive()`` is false)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and alive():
        with (
            contextlib.suppress(OSError),
            socket.create_connection(("127.0.0.1", port), timeout=2) as s,
        ):
            s.sendall(b"GET /api/info HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
            if s.recv(12).startswith(b"HTTP/1.1"):
                return
        time.sleep(0.1)
    raise AssertionError(f"no web view on port {port}")


def stuck_reader(port: int) -> socket.socket:
    """A WebSocket that completes the handshake and never reads again."""
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    return s


# ------------------------------------------------------------------ watcher processes
def _readers_main(port: int, n: int) -> None:
    """``n`` WebSocket readers taking every frame until stdin closes; prints the counts."""
    from websockets.sync.client import connect

    stop = threading.Event()
    got = [0] * n

    def read(i: int) -> None:
        while not stop.is_set():
            with (
                contextlib.suppress(Exception),
                connect(f"ws://127.0.0.1:{port}/ws", max_size=None, open_timeout=5) as ws,
            ):
                while not stop.is_set():
                    try:
                        ws.recv(timeout=1.0)
                        got[i] += 1
                    except TimeoutError:
                        continue
            time.sleep(0.2)

    threads = [threading.Thread(target=read, args=(i,), daemon=True) for i in range(n)]
    for t in threads:
        t.start()
    sys.stdin.read()
    stop.set()
    for t in threads:
        t.join(timeout=5)
    print(json.dumps({"frames": got}), flush=True)


def _browsers_main(port: int, n: int) -> None:
    """``n`` chromium processes with the page open until stdin closes; prints each page's
    count of live frames."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browsers, pages = [], []
        for _ in range(n):
            b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            browsers.append(b)
            page = b.new_page()
            page.goto(f"http://127.0.0.1:{port}/")
            pages.append(page)
        print("open", flush=True)
        sys.stdin.read()
        frames = []
        for page in pages:
            try:
                frames.append(page.evaluate("() => window.gcs.live.frames"))
            except Exception:
                frames.append(None)
        for b in browsers:
            b.close()
    print(json.dumps({"frames": frames}), flush=True)


@contextlib.contextmanager
def watching(kind: str, port: int | None) -> Iterator[dict[str, Any]]:
    """The watchers of ``kind`` on the page at ``port`` for the ``with`` block; the dict
    gets their frame counts at the end."""
    out: dict[str, Any] = {}
    if kind in ("none", "web"):
        yield out
        return
    assert port is not None
    mode = "--_readers" if kind == "readers" else "--_browsers"
    proc = subprocess.Popen(
        [sys.executable, __file__, mode, str(port), "5"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    stuck = None
    try:
        if kind == "browsers":
            line = proc.stdout.readline() if proc.stdout else ""
            if line.strip() != "open":
                raise AssertionError(f"browsers did not open: {line!r}")
        stuck = stuck_reader(port)
        yield out
    finally:
        if stuck is not None:
            stuck.close()
        try:
            got, _ = proc.communicate("", timeout=60)
            out.update(json.loads(got.strip().splitlines()[-1]))
        except (subprocess.TimeoutExpired, ValueError, IndexError):
            proc.kill()
            proc.wait(timeout=10)


# ------------------------------------------------------------------ stations
def fly_run(mission: Path, out: Path, speed: float, watch: str) -> dict[str, Any]:
    """``gcs run --headless`` with ``watch``; what :func:`figures` reads plus the watchers'."""
    port = free_port() if watch != "none" else None
    cmd = [
        str(GCS),
        "run",
        str(mission),
        "--headless",
        "--out",
        str(out),
        "--quiet",
        "--speed",
        f"{speed:g}",
    ]
    if port is not None:
        cmd += ["--web", f"127.0.0.1:{port}"]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    try:
        if port is not None:
            wait_up(port, 60, lambda: proc.poll() is None)
        with watching(watch, port) as seen:
            _, err = proc.communicate(timeout=600)
        if proc.returncode not in (0, 1):
            raise AssertionError(f"gcs run exited {proc.returncode}: {err[-500:]}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
    return {**figures(out), "watchers": seen}


def fly_tui(mission: Path, out: Path, speed: float, watch: str) -> dict[str, Any]:
    """The terminal station (``gcs fly`` with ``--web`` unless ``none``) flown by its keys."""
    from gcs.mission import load_mission
    from gcs.tui.app import GroundStationApp
    from gcs.tui.screens import ConfirmScreen, PreflightScreen
    from gcs.tui.session import SessionAdapter
    from gcs.web.live import web_options

    port = free_port() if watch != "none" else None
    web = None if port is None else web_options(f"127.0.0.1:{port}")
    app = GroundStationApp(
        mission_path=mission,
        speed=speed,
        web=web,
        session_factory=lambda m: SessionAdapter(m, speed=speed, run_dir=out),
    )
    seen: dict[str, Any] = {}

    async def until(pilot: Any, cond: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if cond():
                return
            await pilot.pause(0.2)
        raise AssertionError(f"timed out waiting for {what}")

    async def scenario() -> None:
        async with app.run_test(size=(140, 42)) as pilot:
            if port is not None:
                await asyncio.to_thread(wait_up, port, 30)
            with watching(watch, port) as got:
                await pilot.press("c")
                await until(
                    pilot, lambda: isinstance(app.screen, PreflightScreen), 120, "preflight"
                )
                await pilot.press("enter")
                await pilot.press("t")
                await until(pilot, lambda: isinstance(app.screen, ConfirmScreen), 10, "confirm")
                await pilot.press("y")
                await until(pilot, lambda: app.view.phase == "ready", 120, "take-off")
                await pilot.press("s")
                await until(pilot, lambda: isinstance(app.screen, ConfirmScreen), 10, "confirm")
                await pilot.press("y")
                m = load_mission(mission)
                flight_s = (m.plan.track_duration_s + m.plan.hold_s + 60) / speed
                await until(pilot, lambda: app.view.phase == "tracking", 60, "tracking")
                await until(
                    pilot,
                    lambda: (
                        app.busy is None and not app.view.armed and app.view.landed == "ON_GROUND"
                    ),
                    flight_s + 120,
                    "landed",
                )
                await pilot.press("q")
                await until(pilot, lambda: not app.is_running, 60, "quit")
            seen.update(got)

    asyncio.run(scenario())
    return {**figures(out), "watchers": seen}


def figures(run: Path) -> dict[str, Any]:
    """summary.json's result, steps and missed periods; control.csv's age_wall_s (s)."""
    s = json.loads((run / "summary.json").read_text())
    with open(run / "control.csv", newline="") as fh:
        ages = sorted(
            float(r["age_wall_s"]) for r in csv.DictReader(fh) if r["age_wall_s"] not in ("", "nan")
        )
    p99 = ages[min(len(ages) - 1, int(0.99 * len(ages)))] if ages else None
    return {
        "result": s.get("result"),
        "steps": s.get("steps"),
        "missed_periods": s.get("missed_periods"),
        "age_wall_ms_median": None if not ages else round(1000 * statistics.median(ages), 1),
        "age_wall_ms_p99": None if p99 is None else round(1000 * p99, 1),
    }


def machine() -> dict[str, Any]:
    model = ""
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as fh:
        model = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), "")
    return {
        "cpu": model,
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "kernel": platform.release(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--station", choices=("run", "fly"), default="run")
    ap.add_argument("--mission", type=Path, default=ROOT / "missions" / "paper_obstacle.toml")
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--watch", default=",".join(WATCH))
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    kinds = [k.strip() for k in a.watch.split(",") if k.strip()]
    bad = [k for k in kinds if k not in WATCH]
    if bad or a.runs < 1 or not 0.01 <= a.speed <= 1000:
        print(
            f"error: --watch {bad} (choose from {', '.join(WATCH)}), --runs >= 1, "
            "--speed 0.01..1000",
            file=sys.stderr,
        )
        return 2
    fly = fly_run if a.station == "run" else fly_tui
    rows = []
    print(f"machine: {machine()}", flush=True)
    print(f"station {a.station}, {a.mission.name}, --speed {a.speed:g}", flush=True)
    with tempfile.TemporaryDirectory(prefix="gcs-web-bench-") as tmp:
        for i in range(a.runs):
            for kind in kinds:
                load0 = os.getloadavg()[0]
                r = fly(a.mission.resolve(), Path(tmp) / f"{kind}-{i}", a.speed, kind)
                r.update(
                    watch=kind,
                    run=i,
                    load1_before=round(load0, 1),
                    load1_after=round(os.getloadavg()[0], 1),
                )
                rows.append(r)
                print(
                    f"{kind:9} run {i}: missed {r['missed_periods']} of {r['steps']} steps, "
                    f"age_wall median {r['age_wall_ms_median']} ms p99 {r['age_wall_ms_p99']}"
                    f" ms, {r['result']}, load {r['load1_before']}->{r['load1_after']}, "
                    f"watchers {r['watchers']}",
                    flush=True,
                )
    if a.json:
        a.json.write_text(
            json.dumps(
                {
                    "machine": machine(),
                    "station": a.station,
                    "mission": a.mission.name,
                    "speed": a.speed,
                    "rows": rows,
                },
                indent=1,
            )
        )
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] in ("--_readers", "--_browsers"):
        (_readers_main if sys.argv[1] == "--_readers" else _browsers_main)(
            int(sys.argv[2]), int(sys.argv[3])
        )
        sys.exit(0)
    sys.exit(main())
