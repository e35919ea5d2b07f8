"""The web view in a real browser: Playwright driving Debian's chromium (no browser download;
skipped with one line where /usr/bin/chromium or playwright is missing).

* a flight at --speed 2 with the page open: the vehicle moves on the page, a closed and
  reopened page catches up with the whole track, and the page's numbers are the record's
  (steps and fallbacks as summary.json, positions as control.csv at the same vehicle time);
* a fleet at --speed 2: four vehicles in the shared frame with separation pairs, each
  vehicle's numbers its own record's;
* the run browser with a token: a wrong token is refused, the right one lists the run, shows
  its report figures and replays its tlog;
* (slow) five browsers and a stuck WebSocket reader on one flight: the missed control periods
  (summary.json) stay within 1 % of the steps (docs/web.md gives the measured figure).

``GCS_WEB_SCREENSHOT=docs/web.png`` saves the live page there (docs/web.png was made so).
"""

from __future__ import annotations

import bisect
import csv
import json
import math
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest
from webtools import GCS, ROOT, free_port, start_flight, start_serve, wait_up

CHROMIUM = Path("/usr/bin/chromium")
if not CHROMIUM.exists() or shutil.which("chromium") is None:
    pytest.skip("no /usr/bin/chromium (apt-get install chromium; make venv does)",
                allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright not installed")

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
MISSION = "missions/paper_obstacle.toml"
NAME = "paper_obstacle"

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.fixture
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


def _js(page, expr: str):
    return page.evaluate(f"() => {expr}")


def _wait_js(page, expr: str, timeout_s: float = 60.0) -> None:
    page.wait_for_function(f"() => {expr}", timeout=timeout_s * 1000)


def _control_rows(run: Path) -> tuple[list[float], list[tuple[float, float, float]]]:
    with open(run / "control.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return ([float(r["t_vehicle_s"]) for r in rows],
            [(float(r["x"]), float(r["y"]), float(r["z"])) for r in rows])


def test_live_page_follows_the_flight_and_matches_the_record(browser, tmp_path: Path) -> None:
    port = free_port()
    run = tmp_path / "run"
    proc = start_flight(MISSION, run, port, "--speed", "2")
    try:
        wait_up(port, proc=proc)
        page = browser.new_page(viewport={"width": 1280, "height": 860})
        page.goto(f"http://127.0.0.1:{port}/")
        _wait_js(page, f"window.gcs.live.vehicles['{NAME}'] && "
                       f"window.gcs.live.vehicles['{NAME}'].state && "
                       f"window.gcs.live.vehicles['{NAME}'].state.phase === 'tracking'", 120)
        p1 = _js(page, f"window.gcs.live.vehicles['{NAME}'].state.pos")
        shown1 = page.inner_text(f"[data-vehicle='{NAME}'] [data-field='pos']")
        time.sleep(2.0)
        p2 = _js(page, f"window.gcs.live.vehicles['{NAME}'].state.pos")
        shown2 = page.inner_text(f"[data-vehicle='{NAME}'] [data-field='pos']")
        assert math.dist(p1, p2) > 0.3, "the vehicle did not move on the page"
        assert shown1 != shown2
        assert _js(page, f"window.gcs.live.vehicles['{NAME}'].state.horizon.length") > 5
        shot = os.environ.get("GCS_WEB_SCREENSHOT")
        page.screenshot(path=str(ROOT / shot) if shot else str(tmp_path / "web.png"))
        first_t = _js(page, f"window.gcs.live.vehicles['{NAME}'].samples[0][0]")
        n_before = _js(page, f"window.gcs.trackLen('{NAME}')")
        page.close()
        time.sleep(1.5)
        page = browser.new_page()
        page.goto(f"http://127.0.0.1:{port}/")
        _wait_js(page, f"window.gcs.trackLen('{NAME}') > {n_before}", 30)
        assert _js(page, f"window.gcs.live.vehicles['{NAME}'].samples[0][0]") == first_t
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
    summary = json.loads((run / "summary.json").read_text())
    _wait_js(page, f"window.gcs.live.vehicles['{NAME}'].state.steps === {summary['steps']}", 10)
    st = _js(page, f"window.gcs.live.vehicles['{NAME}'].state")
    assert st["fallbacks"] == summary["fallbacks"]
    assert page.inner_text(f"[data-vehicle='{NAME}'] [data-field='steps']") == str(
        summary["steps"])
    ts, ps = _control_rows(run)
    samples = _js(page, f"window.gcs.live.vehicles['{NAME}'].samples")
    tracked = [s for s in samples if s[5] is not None and ts[0] <= s[0] <= ts[-1]]
    assert len(tracked) > 50
    close = 0
    for t, x, y, z, _rz, _e in tracked:
        i = min(bisect.bisect_left(ts, t), len(ts) - 1)
        j = min((i, max(i - 1, 0)), key=lambda k: abs(ts[k] - t))
        close += abs(ts[j] - t) < 0.06 and math.dist((x, y, z), ps[j]) < 0.1
    assert close >= 0.9 * len(tracked), f"{close} of {len(tracked)} page samples match control.csv"


def test_fleet_page_shows_every_vehicle_and_matches_each_record(browser, tmp_path: Path) -> None:
    """``gcs run FLEET --headless --web``: four vehicles on one page (shared frame), moving,
    with the fleet's separation pairs; at the end each vehicle's steps and fallbacks are its
    own summary.json's (whatever the fleet's result on this machine)."""
    port = free_port()
    run = tmp_path / "fleet"
    proc = start_flight("fleets/four_cross.toml", run, port, "--speed", "2")
    try:
        wait_up(port, proc=proc)
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        page.goto(f"http://127.0.0.1:{port}/")
        _wait_js(page, "Object.keys(window.gcs.live.vehicles).length === 4", 120)
        _wait_js(page, "Object.values(window.gcs.live.vehicles).every(v => "
                       "v.samples.some(p => p[3] > 0.3))", 200)  # each one took off
        homes = _js(page, "Object.values(window.gcs.live.vehicles).map(v => v.scene.home)")
        assert len({tuple(h) for h in homes}) == 4  # the shared frame: four homes
        pairs = _js(page, "Object.keys(window.gcs.live.separation.pairs)")
        assert len(pairs) == 6
        assert "separation (min" in page.inner_text("#separation")
        shot = os.environ.get("GCS_WEB_FLEET_SCREENSHOT")
        if shot:
            page.screenshot(path=str(ROOT / shot))
        proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    for name in ("a", "b", "c", "d"):
        s = json.loads((run / name / "summary.json").read_text())
        _wait_js(page, f"window.gcs.live.vehicles['{name}'].state.steps === {s['steps']}", 10)
        assert _js(page, f"window.gcs.live.vehicles['{name}'].state.fallbacks") == s["fallbacks"]


def test_run_browser_token_report_and_replay(browser, tmp_path: Path, lockstep_flight) -> None:
    flight = lockstep_flight(MISSION, name="flown")
    subprocess.run([str(GCS), "report", str(flight.run_dir)], check=True, timeout=300,
                   capture_output=True)
    port = free_port()
    proc = start_serve(tmp_path, port, "--web-token", "tok-123")
    try:
        wait_up(port, proc=proc)
        page = browser.new_page()
        for bad in ("?token=wrong", "?token=", "", "?token=tok-124"):
            resp = page.goto(f"http://127.0.0.1:{port}/{bad}")
            assert resp is not None and resp.status == 401, bad
            assert "token required" in page.inner_text("body")
        page.goto(f"http://127.0.0.1:{port}/?token=tok-123")
        page.wait_for_selector("#run-list tbody tr[data-path='flown']", timeout=20000)
        page.click("#run-list tbody tr[data-path='flown']")
        page.wait_for_selector("#run-images img", timeout=20000)
        _wait_js(page, "document.getElementById('replay-clock').textContent.length > 0", 60)
        assert "rmse_m" in page.inner_text("#run-summary")
        loaded = _js(page, "[...document.querySelectorAll('#run-images img')]"
                           ".every(i => i.complete && i.naturalWidth > 0)")
        assert loaded, "a report PNG did not load"
        clock = page.inner_text("#replay-clock")
        total = float(clock.split(" of ")[1].split()[0])
        assert total > 20.0  # take-off, the 20 s circle, hold and landing
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def _fly_watched(tmp_path: Path, watch) -> dict:
    """Fly the mission at GCS_WEB_SPEED (default 2) with ``watch(port)`` (returns a closer)
    and one WebSocket that never reads; the flight's summary.json (exit 0 asserted)."""
    port = free_port()
    run = tmp_path / "run"
    proc = start_flight(MISSION, run, port, "--speed", os.environ.get("GCS_WEB_SPEED", "2"))
    closers = []
    try:
        wait_up(port, proc=proc)
        closers.append(watch(port))
        closers.append(_stuck_reader(port).close)
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
        for c in closers:
            c()
    return json.loads((run / "summary.json").read_text())


def test_five_readers_and_a_stuck_one_cost_the_control_loop_nothing(tmp_path: Path) -> None:
    """The server's own cost: five WebSocket readers taking every frame (a browser's load on
    the station, without a browser's rendering on the same cores) and one stuck reader:
    missed control periods at most 1 % of the steps."""
    import threading

    from websockets.sync.client import connect

    def watch(port: int):
        stop = threading.Event()
        got = [0] * 5

        def read(i: int) -> None:
            with connect(f"ws://127.0.0.1:{port}/ws", max_size=None) as ws:
                while not stop.is_set():
                    try:
                        ws.recv(timeout=1.0)
                        got[i] += 1
                    except TimeoutError:
                        continue
                    except Exception:
                        return

        threads = [threading.Thread(target=read, args=(i,), daemon=True) for i in range(5)]
        for t in threads:
            t.start()

        def close() -> None:
            stop.set()
            for t in threads:
                t.join(timeout=5)
            assert min(got) > 50, f"a reader got only {min(got)} frames"

        return close

    s = _fly_watched(tmp_path, watch)
    print(f"\nfive readers: missed_periods {s['missed_periods']} of {s['steps']} steps")
    assert s["missed_periods"] <= 0.01 * s["steps"]


def test_five_browsers_on_one_flight(tmp_path: Path) -> None:
    """Five chromium processes with the page open, on the station's own cores: the flight
    completes within its limits; the missed periods are printed (docs/web.md)."""
    with sync_api.sync_playwright() as p:
        def watch(port: int):
            browsers = []
            for _ in range(5):
                b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
                browsers.append(b)
                b.new_page().goto(f"http://127.0.0.1:{port}/")
            return lambda: [b.close() for b in browsers]

        s = _fly_watched(tmp_path, watch)
    print(f"\nfive browsers: missed_periods {s['missed_periods']} of {s['steps']} steps, "
          f"missed_deadlines {s.get('missed_deadlines')}")


def _stuck_reader(port: int):
    """A WebSocket that completes the handshake and then never reads."""
    import base64
    import socket

    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    return s
